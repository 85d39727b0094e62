"""What an effect is, on the plant side.

An *effect* is a physical phenomenon the nominal rig model leaves out
(spec §3 tables). On the plant side each effect has

* an id and the rig kind it applies to,
* named parameters with units and physical bounds (which may depend on the
  rig: a friction torque is bounded by the motor's peak torque),
* ``apply(truth, params) -> truth``: how it changes the *truth description*
  (``ArmTruth`` / ``ScaraTruth``), the complete list of knobs the simulation
  kernels understand. The kernels turn a truth description into arrays.

The physics terms themselves (friction laws, dead zones, delay lines,
gravity of a tilted plane …) are functions in the effect's own module, called
by the kernels, so the simulated driver, offline simulation and analysis all
run the very same code. What the *analysis* knows about an effect (its
residual signature, how to fit it, its explanation) lives in
``analysis/signatures/``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from plant.errors import InputError


@dataclass(frozen=True)
class ArmTruth:
    """Everything the flexible-arm kernel can simulate beyond the nominal rig.

    All zero/empty = the nominal model of the rig file (spec §1): torque applied
    instantly and clipped at ``motor.peak_torque``.
    """

    extra_modes: int = 0                 # bending modes beyond model.modes
    payload: float = 0.0                 # kg, extra point mass at the tip
    coulomb: float = 0.0                 # N m, Coulomb/static friction at the hub (motor side)
    viscous: float = 0.0                 # N m s/rad, viscous friction at the hub (motor side)
    damping_ratio: float = 0.0           # –, modal damping of every bending mode
    amp_time_constant: float = 0.0       # s, first-order lag of the delivered torque
    torque_limit: float | None = None    # N m, delivered torque clip below the peak torque
    sensor_delay: float = 0.0            # s, pure delay of every measured channel
    gauge_offsets: tuple[float, ...] = ()  # –, constant bias per strain channel
    tilt_angle: float = 0.0              # rad, tilt of the plane of motion
    tilt_azimuth: float = -1.5707963267948966  # rad, hub angle θ that points downhill (base_tilt)
    compliance: float = 0.0              # N m/rad, rotor–clamp spring (0 = rigid)
    backlash: float = 0.0                # rad, dead-band width between rotor and hub
    nonlinear: bool = True               # keep the nonlinear terms of (1.7)–(1.8)
    foreshortening: bool = True          # with them the stiffening G (consistent 2nd order); False: N only, as the seed
    user_terms: tuple = ()               # plant.effects.user.UserTerm: user-defined terms (spec §3.2)


@dataclass(frozen=True)
class ScaraTruth:
    """Everything the SCARA kernel can simulate beyond the nominal rig."""

    viscous: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m s/rad, N m s/rad, N s/m
    coulomb: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m, N m, N
    payload: float = 0.0                                   # kg at the end effector
    sensor_delay: float = 0.0                              # s


@dataclass(frozen=True)
class ParamDef:
    """One effect parameter.

    ``bounds(rig) -> (lo, hi)`` gives the physical range; ``size(rig)`` the
    length for list-valued parameters (``None`` = scalar).
    """

    name: str
    unit: str
    bounds: Callable[[Any], tuple[float, float]]
    size: Callable[[Any], int] | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class EffectDef:
    """An effect on the plant side: id, kinds, parameters, and how it changes the truth."""

    id: str
    kinds: tuple[str, ...]
    params: tuple[ParamDef, ...]
    apply: Callable[[Any, Mapping[str, Any], Any], Any]  # (truth, params, rig) -> truth
    physics: str = ""
    optional: tuple[str, ...] = field(default=())  # parameters that may be omitted

    def param(self, name: str) -> ParamDef:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def validate(self, params: Mapping[str, Any], rig: Any) -> dict[str, Any]:
        """Check names, shapes and bounds; return a clean copy (floats, tuples)."""
        out: dict[str, Any] = {}
        known = {p.name for p in self.params}
        for k in params:
            if k not in known:
                raise InputError(f"effect {self.id!r}: unknown parameter {k!r}; "
                                 f"expected {', '.join(sorted(known))}")
        for p in self.params:
            if p.name not in params:
                if p.name in self.optional:
                    continue
                raise InputError(f"effect {self.id!r}: parameter {p.name!r} ({p.unit}) is missing")
            v = params[p.name]
            lo, hi = p.bounds(rig)
            where = f"effect {self.id!r}: {p.name} = {v!r}"
            if p.size is not None:
                n = p.size(rig)
                vals = list(v) if isinstance(v, (list, tuple)) else [v] * n
                if len(vals) != n:
                    raise InputError(f"{where}: expected a list of {n} values ({p.unit})")
                for e in vals:
                    _check_scalar(where, e, lo, hi, p.unit, False)
                out[p.name] = tuple(float(e) for e in vals)
            else:
                out[p.name] = _check_scalar(where, v, lo, hi, p.unit, p.integer)
        return out


def _check_scalar(where: str, v: Any, lo: float, hi: float, unit: str, integer: bool) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{where}: must be a finite number ({unit})")
    if integer and float(v) != int(v):
        raise InputError(f"{where}: must be an integer")
    if not lo <= v <= hi:
        raise InputError(f"{where}: outside the physical range [{lo:g}, {hi:g}] {unit}")
    return int(v) if integer else float(v)


@dataclass(frozen=True)
class Effect:
    """An effect instance: id and parameter values (validated against a rig by ``apply_effects``)."""

    id: str
    params: Mapping[str, Any]

    def __str__(self) -> str:
        ps = ",".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        return f"{self.id}:{ps}" if ps else self.id


def _fmt(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ";".join(f"{e:g}" for e in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def parse_effect(text: str) -> Effect:
    """Parse the CLI form ``ID:param=value[,param=value]``; lists as ``[a;b;c]`` or ``a;b;c``.

    User effects: ``user:NAME:param=value`` (spec §3.2).
    """
    eid, _, rest = text.strip().partition(":")
    if eid == "user":  # user effects: user:NAME[:param=value,...]
        name, _, rest = rest.partition(":")
        eid = f"user:{name}"
        if not name:
            raise InputError(f"effect {text!r}: expected user:NAME:param=value")
    if not eid:
        raise InputError(f"effect {text!r}: expected ID:param=value")
    params: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        k, eq, v = part.partition("=")
        if not eq:
            raise InputError(f"effect {text!r}: {part!r} is not param=value")
        v = v.strip().strip("[]")
        try:
            vals = [float(e) for e in v.split(";")]
        except ValueError:
            raise InputError(f"effect {text!r}: {k.strip()} = {v!r} is not a number") from None
        params[k.strip()] = vals[0] if len(vals) == 1 and ";" not in v else tuple(vals)
    return Effect(eid, params)


def positive(hi: Callable[[Any], float], lo: float = 0.0) -> Callable[[Any], tuple[float, float]]:
    return lambda rig: (lo, hi(rig))


def constant(lo: float, hi: float) -> Callable[[Any], tuple[float, float]]:
    return lambda rig: (lo, hi)


def seq(n: int) -> Callable[[Any], int]:
    return lambda rig: n

