"""Rig files: TOML → typed, validated, immutable descriptions of a rig.

The format is the user-facing contract of ``shared/spec/rig-and-data.md`` §1–2.
All values are SI. Unknown keys and tables are allowed and kept (``extras``),
so a file survives a load → dump round trip. Every problem raises one
:class:`~plant.errors.RigError` naming the key, the value and the rule.

Two kinds exist: :class:`FlexArmRig` (``kind = "flexible_arm"``) and
:class:`ScaraRig` (``kind = "scara"``). :func:`load_rig` accepts a path or the
name of a built-in rig under ``rigs/``.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Union

from plant.effects.modal_damping import DAMPING_LAWS
from plant.errors import RigError
from plant.flexarm.structure import AUTO, BOUNDARIES, MAX_MODES, choose_structure
from plant.tomlio import dumps_toml

KINDS = ("flexible_arm", "scara")

# Datasheet rotor inertias (seed 001 appendix A, physics-notes §8), kg m²: used
# to split the hub inertia into a motor side and a clamp side when a hidden
# hub compliance or backlash is simulated and the file gives no rotor inertia.
ROTOR_INERTIA = {"0642-31-011": 1.35582e-4, "0643-33-004": 2.14671e-4, "0644-36-012": 2.59865e-4}


# --------------------------------------------------------------------------- flexible arm
@dataclass(frozen=True)
class Beam:
    """Uniform Euler–Bernoulli beam (seed 000 §2.1). SI units."""

    length: float          # m
    width: float           # m
    thickness: float       # m
    youngs_modulus: float  # Pa
    density: float         # kg/m³
    # how structural damping (the modal_damping effect) spreads over the modes: "modal" or "kelvin-voigt"
    # (plant.effects.modal_damping); left out of the file when "modal"
    damping_law: str = field(default="modal", metadata={"omit_default": True})

    @property
    def area(self) -> float:
        """Cross-section, m²."""
        return self.width * self.thickness

    @property
    def second_moment(self) -> float:
        """Second moment of area about the bending axis, I = w t³/12, m⁴."""
        return self.width * self.thickness**3 / 12.0

    @property
    def rho_a(self) -> float:
        """Mass per length ρA, kg/m."""
        return self.density * self.area

    @property
    def ei(self) -> float:
        """Bending stiffness EI, N m²."""
        return self.youngs_modulus * self.second_moment

    @property
    def mass(self) -> float:
        """Beam mass m_b = ρAL, kg."""
        return self.rho_a * self.length


@dataclass(frozen=True)
class Hub:
    inertia: float  # kg m² about the joint axis: rotor + clamp + tach, beam excluded


@dataclass(frozen=True)
class Tip:
    mass: float = 0.0     # kg, point mass at x = L
    inertia: float = 0.0  # kg m², the tip body's own inertia about its centre


AMPLIFIERS = ("current", "voltage")   # motor.amplifier: what the drive's command sets (torque, or voltage)


@dataclass(frozen=True)
class Motor:
    torque_constant: float     # N m / A
    back_emf_constant: float   # V s / rad
    resistance: float          # Ω, winding + terminal
    inductance: float          # H
    peak_torque: float         # N m
    continuous_torque: float | None = None   # N m
    friction_torque_max: float | None = None  # N m (datasheet, not in the nominal model)
    rotor_inertia: float | None = None       # kg m², part of hub.inertia on the motor side
    model: str | None = None
    # "current" (torque) or "voltage" mode, see below; left out of the file when "current", so that rig
    # versions stored before the option existed keep their digests
    amplifier: str = field(default="current", metadata={"omit_default": True})

    @property
    def back_emf_damping(self) -> float:
        """b = K_T·K_E/R, N m s/rad, on the motor shaft behind a voltage amplifier (0 behind a current one).

        A voltage amplifier applies V = (R/K_T)·u (u in N m of stall torque, seed 002 §2's chain); the
        winding then gives L di/dt = V − R i − K_E ω, so at low frequency τ = K_T i = u − b ω. A current
        amplifier's loop cancels the back-EMF: τ = u.
        """
        return self.torque_constant * self.back_emf_constant / self.resistance if self.amplifier == "voltage" else 0.0

    @property
    def electrical_time_constant(self) -> float:
        """T_e = L/R, s: the winding's lag of the torque behind a voltage amplifier (0 behind a current one)."""
        return self.inductance / self.resistance if self.amplifier == "voltage" else 0.0

    def rotor_inertia_or_default(self, hub_inertia: float) -> float:
        """Rotor-side inertia for drive-train effects, kg m².

        The file's ``rotor_inertia`` if given, else the datasheet value of a
        known motor model, else 10 % of the hub inertia; never more than 90 %
        of the hub inertia (the clamp side must keep some).
        """
        j = self.rotor_inertia
        if j is None:
            j = ROTOR_INERTIA.get(self.model or "", 0.1 * hub_inertia)
        return min(j, 0.9 * hub_inertia)


@dataclass(frozen=True)
class Gauges:
    positions: tuple[float, ...]  # m from the joint axis


@dataclass(frozen=True)
class ArmSensors:
    encoder_counts: int = 16384  # per revolution
    tach_noise: float = 0.15     # rad/s, standard deviation
    strain_noise: float = 1.5e-6  # –, standard deviation per gauge

    @property
    def encoder_step(self) -> float:
        """Angle quantum, rad."""
        return 2.0 * math.pi / self.encoder_counts


@dataclass(frozen=True)
class ModelOptions:
    """The nominal model's structure (``plant.flexarm.structure``): resolved, never "auto".

    ``pinned`` names the keys the rig file fixed; the others were chosen by
    ``choose_structure`` and are written back as left out.
    """

    modes: int = 2
    boundary: str = "pinned-free"
    pinned: tuple[str, ...] = ()


@dataclass(frozen=True)
class Sampling:
    rate: float = 1000.0  # Hz

    @property
    def period(self) -> float:
        """Sample time, s."""
        return 1.0 / self.rate


@dataclass(frozen=True)
class FlexArmRig:
    name: str
    arm: Beam
    hub: Hub
    tip: Tip
    motor: Motor
    gauges: Gauges
    sensors: ArmSensors
    model: ModelOptions
    sampling: Sampling
    extras: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    kind: str = "flexible_arm"

    @property
    def channels(self) -> tuple[str, ...]:
        """Measurement columns (spec §1), time excluded."""
        return ("torque", "theta", "theta_dot") + tuple(f"eps{k + 1}" for k in range(len(self.gauges.positions)))

    @property
    def input_channels(self) -> tuple[str, ...]:
        return ("torque",)


# --------------------------------------------------------------------------- SCARA
@dataclass(frozen=True)
class ScaraLink:
    length: float    # m
    mass: float      # kg, link body
    com: float       # m from the joint
    inertia: float   # kg m² about the centre of gravity
    end_mass: float  # kg at the link's end (next motor)


@dataclass(frozen=True)
class ScaraQuill:
    mass: float          # kg, carried by link 2, moves along z
    stroke: float        # m, 0 ≤ d3 ≤ stroke
    inertia: float = 0.0  # kg m² about its own vertical axis (I₃ of physics-notes §5)


@dataclass(frozen=True)
class ScaraLimits:
    theta1: tuple[float, float]  # rad
    theta2: tuple[float, float]  # rad
    tau1: float  # N m
    tau2: float  # N m
    f3: float    # N


@dataclass(frozen=True)
class ScaraSensors:
    encoder_counts: int = 2**20    # per joint revolution (motor encoder × harmonic drive)
    velocity_noise: float = 1e-3   # rad/s (joints 1–2), m/s (joint 3), standard deviation
    d3_resolution: float = 1e-6    # m, ball-screw encoder quantum


@dataclass(frozen=True)
class ScaraRig:
    name: str
    link1: ScaraLink
    link2: ScaraLink
    link3: ScaraQuill
    limits: ScaraLimits
    sampling: Sampling
    sensors: ScaraSensors = ScaraSensors()
    gravity: float = 9.81  # m/s²
    extras: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    kind: str = "scara"

    @property
    def channels(self) -> tuple[str, ...]:
        """Measurement columns (spec §2), time excluded."""
        return ("tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")

    @property
    def input_channels(self) -> tuple[str, ...]:
        return ("tau1", "tau2", "f3")


Rig = Union[FlexArmRig, ScaraRig]


# --------------------------------------------------------------------------- validation
class _Reader:
    """Reads typed values out of one TOML document, recording which keys were used."""

    def __init__(self, doc: Mapping[str, Any], source: str | None):
        self.doc, self.source, self.used = doc, source, set()

    def fail(self, key: str, value: object, rule: str) -> RigError:
        return RigError(key, value, rule, self.source)

    def table(self, name: str, required: bool = True) -> Mapping[str, Any]:
        t = self.doc.get(name)
        if t is None:
            if required:
                raise self.fail(f"[{name}]", None, "this table is required")
            return {}
        if not isinstance(t, Mapping):
            raise self.fail(name, t, "must be a table")
        return t

    def get(self, section: str, key: str, kind: str, default: Any = ..., *, rule: str = "") -> Any:
        """Read ``section.key`` as ``kind``: 'pos', 'nonneg', 'int>=1', 'posint', 'str', 'pair', 'posvec'."""
        full = f"{section}.{key}"
        self.used.add(full)
        tab = self.doc.get(section, {})
        if not isinstance(tab, Mapping):
            raise self.fail(section, tab, "must be a table")
        if key not in tab:
            if default is ...:
                raise self.fail(full, None, rule or _RULES[kind])
            return default
        v = _check(full, tab[key], kind, self)
        if kind != "any":   # an "any" value is the caller's to check (e.g. model.modes: an integer or "auto")
            check_range(full, v, self.source)
        return v


@dataclass(frozen=True)
class Range:
    """The physically sensible values of one rig key: ``lo <= value <= hi`` in ``unit``.

    Wide enough for any bench rig (a tenfold margin beyond the thesis's and the
    spec's rigs), narrow enough that a typo by orders of magnitude (``1e12`` for
    ``1e3``) is refused when the file is read, not when the loop allocates its ring.
    """

    lo: float
    hi: float
    unit: str

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"must be between {self.lo:g} and {self.hi:g}{unit}"


#: key → range with units, checked for every value read (lists: every element). A key that
#: is not listed has only its kind's rule (> 0, >= 0, …). docs/rigs.md explains the choices.
RANGES: dict[str, Range] = {
    # flexible arm
    "arm.length": Range(0.01, 20.0, "m"),
    "arm.width": Range(1e-4, 1.0, "m"),
    "arm.thickness": Range(1e-5, 0.1, "m"),
    "arm.youngs_modulus": Range(1e6, 1e12, "Pa"),
    "arm.density": Range(10.0, 25000.0, "kg/m³"),
    # a braked (locked) hub is modelled as a very large inertia (identify, tests: 1e5–1e6 kg m²)
    "hub.inertia": Range(1e-9, 1e9, "kg m²"),
    "tip.mass": Range(0.0, 100.0, "kg"),
    "tip.inertia": Range(0.0, 10.0, "kg m²"),
    "motor.torque_constant": Range(1e-4, 100.0, "N m/A"),
    "motor.back_emf_constant": Range(1e-4, 100.0, "V s/rad"),
    "motor.resistance": Range(1e-4, 1e4, "Ω"),
    "motor.inductance": Range(1e-9, 10.0, "H"),
    "motor.peak_torque": Range(1e-4, 1e4, "N m"),
    "motor.continuous_torque": Range(1e-4, 1e4, "N m"),
    "motor.friction_torque_max": Range(0.0, 1e3, "N m"),
    "motor.rotor_inertia": Range(1e-10, 100.0, "kg m²"),
    "gauges.positions": Range(1e-4, 20.0, "m"),
    "sensors.encoder_counts": Range(4, 2**32, "counts/rev"),
    "sensors.tach_noise": Range(0.0, 100.0, "rad/s"),
    "sensors.strain_noise": Range(0.0, 1e-2, ""),
    "model.modes": Range(1, 10, "modes"),
    # both kinds: the loop allocates its ring and its schedule from the rate
    "sampling.rate": Range(1.0, 20000.0, "Hz"),
    # SCARA
    "link1.length": Range(1e-3, 10.0, "m"),
    "link1.mass": Range(0.0, 1000.0, "kg"),
    "link1.com": Range(0.0, 10.0, "m"),
    "link1.inertia": Range(0.0, 1000.0, "kg m²"),
    "link1.end_mass": Range(0.0, 1000.0, "kg"),
    "link2.length": Range(1e-3, 10.0, "m"),
    "link2.mass": Range(0.0, 1000.0, "kg"),
    "link2.com": Range(0.0, 10.0, "m"),
    "link2.inertia": Range(0.0, 1000.0, "kg m²"),
    "link2.end_mass": Range(0.0, 1000.0, "kg"),
    "link3.mass": Range(1e-3, 1000.0, "kg"),
    "link3.stroke": Range(1e-3, 10.0, "m"),
    "link3.inertia": Range(0.0, 100.0, "kg m²"),
    "limits.theta1": Range(-2 * math.pi, 2 * math.pi, "rad"),
    "limits.theta2": Range(-2 * math.pi, 2 * math.pi, "rad"),
    "limits.tau1": Range(1e-3, 1e5, "N m"),
    "limits.tau2": Range(1e-3, 1e5, "N m"),
    "limits.f3": Range(1e-3, 1e5, "N"),
    "environment.gravity": Range(0.0, 30.0, "m/s²"),
    "sensors.velocity_noise": Range(0.0, 10.0, "rad/s or m/s"),
    "sensors.d3_resolution": Range(0.0, 1e-2, "m"),
}


def check_range(key: str, value: Any, source: str | None = None) -> None:
    """Raise RigError naming key, value, unit and range when ``value`` (or an element) is outside ``RANGES[key]``."""
    rng = RANGES.get(key)
    if rng is None or value is None or isinstance(value, str):
        return
    values = value if isinstance(value, (tuple, list)) else (value,)
    for k, v in enumerate(values):
        if not rng.lo <= v <= rng.hi:
            where = f"{key}[{k}]" if len(values) > 1 or isinstance(value, (tuple, list)) else key
            raise RigError(where, v, rng.text(), source)


_RULES = {
    "pos": "must be a finite number > 0",
    "nonneg": "must be a finite number >= 0",
    "posint": "must be an integer >= 1",
    "str": "must be a string",
    "pair": "must be [min, max] with finite numbers and min <= max",
    "posvec": "must be a non-empty list of finite numbers > 0",
}


def _num(v: Any) -> bool:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond the float range
        return False


def _check(key: str, v: Any, kind: str, r: _Reader) -> Any:
    if kind == "any":  # checked by the caller
        return v
    if kind == "pos":
        if not _num(v) or v <= 0:
            raise r.fail(key, v, _RULES[kind])
        return float(v)
    if kind == "nonneg":
        if not _num(v) or v < 0:
            raise r.fail(key, v, _RULES[kind])
        return float(v)
    if kind == "posint":
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise r.fail(key, v, _RULES[kind])
        return int(v)
    if kind == "str":
        if not isinstance(v, str) or not v.strip():
            raise r.fail(key, v, "must be a non-empty string")
        return v
    if kind == "pair":
        if (not isinstance(v, list) or len(v) != 2 or not all(_num(e) for e in v)):
            raise r.fail(key, v, _RULES[kind])
        if v[0] > v[1]:
            raise r.fail(key, v, f"min {v[0]} is greater than max {v[1]}; must be [min, max] with min <= max")
        return (float(v[0]), float(v[1]))
    if kind == "posvec":
        if not isinstance(v, list) or not v or not all(_num(e) and e > 0 for e in v):
            raise r.fail(key, v, _RULES[kind])
        return tuple(float(e) for e in v)
    raise AssertionError(kind)


def _freeze(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in obj.items()})
    if isinstance(obj, list):
        return tuple(_freeze(v) for v in obj)
    return obj


def _extras(doc: Mapping[str, Any], used: set[str]) -> Mapping[str, Any]:
    """Keys of ``doc`` that the typed model did not consume (kept for round trips)."""
    out: dict[str, Any] = {}
    known = {u.partition(".")[0] for u in used}
    for sec, tab in doc.items():
        if isinstance(tab, Mapping):
            rest = {k: v for k, v in tab.items() if f"{sec}.{k}" not in used}
            if rest or sec not in known:  # an unknown table is kept even when empty
                out[sec] = rest
        elif sec not in used:
            out[sec] = tab
    return _freeze(out)


def _parse_flexarm(r: _Reader) -> FlexArmRig:
    for t in ("arm", "hub", "motor", "gauges"):
        r.table(t)
    arm = Beam(*(r.get("arm", k, "pos") for k in ("length", "width", "thickness", "youngs_modulus", "density")),
               damping_law=r.get("arm", "damping_law", "str", "modal"))
    if arm.damping_law not in DAMPING_LAWS:
        raise r.fail("arm.damping_law", arm.damping_law,
                     f"unknown damping law; must be one of {', '.join(map(repr, DAMPING_LAWS))} (the same ζ on "
                     "every mode, or a viscoelastic beam whose ζ grows with the frequency)")
    hub = Hub(r.get("hub", "inertia", "pos"))
    tip = Tip(r.get("tip", "mass", "nonneg", 0.0), r.get("tip", "inertia", "nonneg", 0.0))
    motor = Motor(
        torque_constant=r.get("motor", "torque_constant", "pos"),
        back_emf_constant=r.get("motor", "back_emf_constant", "pos"),
        resistance=r.get("motor", "resistance", "pos"),
        inductance=r.get("motor", "inductance", "pos"),
        peak_torque=r.get("motor", "peak_torque", "pos"),
        continuous_torque=r.get("motor", "continuous_torque", "pos", None),
        friction_torque_max=r.get("motor", "friction_torque_max", "nonneg", None),
        rotor_inertia=r.get("motor", "rotor_inertia", "pos", None),
        model=r.get("motor", "model", "str", None),
        amplifier=r.get("motor", "amplifier", "str", "current"),
    )
    if motor.amplifier not in AMPLIFIERS:
        raise r.fail("motor.amplifier", motor.amplifier,
                     f"unknown amplifier mode; must be one of {', '.join(map(repr, AMPLIFIERS))} "
                     "(a current amplifier commands torque; a voltage amplifier leaves the back-EMF and the winding)")
    if motor.continuous_torque is not None and motor.continuous_torque > motor.peak_torque:
        raise r.fail("motor.continuous_torque", motor.continuous_torque,
                     f"must not exceed motor.peak_torque = {motor.peak_torque}")
    if motor.rotor_inertia is not None and motor.rotor_inertia >= hub.inertia:
        raise r.fail("motor.rotor_inertia", motor.rotor_inertia,
                     f"must be less than hub.inertia = {hub.inertia} (the rotor is part of the hub)")
    positions = r.get("gauges", "positions", "posvec")
    for k, x in enumerate(positions):
        if x > arm.length:
            raise r.fail(f"gauges.positions[{k}]", x, f"gauge beyond the beam: must be <= arm.length = {arm.length} m")
    if list(positions) != sorted(set(positions)):
        raise r.fail("gauges.positions", list(positions), "must be strictly increasing (distinct gauges, hub to tip)")
    sensors = ArmSensors(
        encoder_counts=r.get("sensors", "encoder_counts", "posint", 16384),
        tach_noise=r.get("sensors", "tach_noise", "nonneg", 0.15),
        strain_noise=r.get("sensors", "strain_noise", "nonneg", 1.5e-6),
    )
    modes = r.get("model", "modes", "any", None)
    if modes is not None and modes != AUTO:
        if isinstance(modes, (int, float)) and not isinstance(modes, bool):
            check_range("model.modes", modes, r.source)      # a number: its range, in words
        modes = _check("model.modes", modes, "posint", r)
        if modes > MAX_MODES:
            raise r.fail("model.modes", modes, f"must be between 1 and {MAX_MODES}, or \"auto\"")
    boundary = r.get("model", "boundary", "str", None)
    if boundary is not None and boundary not in BOUNDARIES + (AUTO,):
        raise r.fail("model.boundary", boundary,
                     f"unknown boundary; must be one of {', '.join(map(repr, BOUNDARIES + (AUTO,)))}")
    chosen = choose_structure(modes, boundary)
    sampling = Sampling(r.get("sampling", "rate", "pos", 1000.0))
    return FlexArmRig(
        name=r.get("rig", "name", "str"), arm=arm, hub=hub, tip=tip, motor=motor,
        gauges=Gauges(positions), sensors=sensors,
        model=ModelOptions(chosen.modes, chosen.boundary, chosen.pinned),
        sampling=sampling, extras=_extras(r.doc, r.used | {"rig.kind"}),
    )


def _parse_link(r: _Reader, name: str) -> ScaraLink:
    r.table(name)
    link = ScaraLink(
        length=r.get(name, "length", "pos"), mass=r.get(name, "mass", "nonneg"),
        com=r.get(name, "com", "nonneg"), inertia=r.get(name, "inertia", "nonneg"),
        end_mass=r.get(name, "end_mass", "nonneg"),
    )
    if link.com > link.length:
        raise r.fail(f"{name}.com", link.com, f"centre of gravity beyond the link: must be <= {name}.length = {link.length} m")
    return link


def _parse_scara(r: _Reader) -> ScaraRig:
    link1, link2 = _parse_link(r, "link1"), _parse_link(r, "link2")
    r.table("link3")
    link3 = ScaraQuill(r.get("link3", "mass", "pos"), r.get("link3", "stroke", "pos"),
                       r.get("link3", "inertia", "nonneg", 0.0))
    r.table("limits")
    limits = ScaraLimits(
        theta1=r.get("limits", "theta1", "pair"), theta2=r.get("limits", "theta2", "pair"),
        tau1=r.get("limits", "tau1", "pos"), tau2=r.get("limits", "tau2", "pos"), f3=r.get("limits", "f3", "pos"),
    )
    gravity = r.get("environment", "gravity", "nonneg", 9.81)
    if limits.f3 <= link3.mass * gravity:
        raise r.fail("limits.f3", limits.f3, f"must exceed the quill's weight m3*g = {link3.mass * gravity:.3g} N, or it cannot be held up")
    sensors = ScaraSensors(
        encoder_counts=r.get("sensors", "encoder_counts", "posint", 2**20),
        velocity_noise=r.get("sensors", "velocity_noise", "nonneg", 1e-3),
        d3_resolution=r.get("sensors", "d3_resolution", "nonneg", 1e-6),
    )
    return ScaraRig(
        name=r.get("rig", "name", "str"), link1=link1, link2=link2, link3=link3, limits=limits,
        sampling=Sampling(r.get("sampling", "rate", "pos", 1000.0)), sensors=sensors, gravity=gravity,
        extras=_extras(r.doc, r.used | {"rig.kind"}),
    )


def parse_rig(doc: Mapping[str, Any], source: str | None = None) -> Rig:
    """Validate a parsed TOML document and return the typed rig.

    Raises
    ------
    RigError
        Naming the first offending key, its value and the rule.
    """
    r = _Reader(doc, source)
    r.table("rig")
    kind = r.get("rig", "kind", "str", rule=f"must be one of {', '.join(map(repr, KINDS))}")
    if kind not in KINDS:
        raise r.fail("rig.kind", kind, f"unknown kind; must be one of {', '.join(map(repr, KINDS))}")
    return _parse_flexarm(r) if kind == "flexible_arm" else _parse_scara(r)


def loads_rig(text: str, source: str | None = None) -> Rig:
    """Parse rig TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        at = re.search(r"at line (\d+), column \d+", str(exc))
        lines = text.splitlines()
        if at and 1 <= int(at.group(1)) <= len(lines):
            key, value = f"line {at.group(1)}", lines[int(at.group(1)) - 1].strip()
        else:
            key, value = "(file)", lines[-1].strip() if lines else ""
        raise RigError(key, value, f"is not valid TOML: {exc}", source) from None
    return parse_rig(doc, source)


def builtin_rig_names() -> list[str]:
    """Names of the rigs shipped under ``rigs/``."""
    return sorted(p.name[:-5] for p in resources.files("rigs").iterdir() if p.name.endswith(".toml"))


def builtin_rig_path(name: str) -> Path:
    return Path(str(resources.files("rigs").joinpath(f"{name}.toml")))


def load_rig(path_or_name: str | Path) -> Rig:
    """Load a rig from a TOML path, or a built-in rig by name (``"flexarm-default"``)."""
    p = Path(path_or_name)
    if not p.exists():
        if isinstance(path_or_name, str) and path_or_name in builtin_rig_names():
            p = builtin_rig_path(path_or_name)
        else:
            raise RigError("(file)", str(path_or_name),
                           f"no such file and no built-in rig of that name (built-in: {', '.join(builtin_rig_names())})")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError("(file)", str(p), f"cannot be read as a UTF-8 text file: {exc}") from None
    return loads_rig(text, source=str(p))


# --------------------------------------------------------------------------- writing
def _section_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if v is None or (f.metadata.get("omit_default") and v == f.default):
            continue
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """The rig as a plain nested dict in file layout (extras included)."""
    doc: dict[str, Any] = {"rig": {"name": rig.name, "kind": rig.kind}}
    for f in fields(rig):
        v = getattr(rig, f.name)
        if isinstance(v, ModelOptions):  # only what the file pinned: the rest stays the reader's choice
            if v.pinned:
                doc["model"] = {k: getattr(v, k) for k in v.pinned}
        elif is_dataclass(v):
            doc[f.name] = _section_dict(v)
    if isinstance(rig, ScaraRig) and rig.gravity != 9.81:
        doc["environment"] = {"gravity": rig.gravity}

    def thaw(o: Any) -> Any:
        if isinstance(o, Mapping):
            return {k: thaw(v) for k, v in o.items()}
        if isinstance(o, tuple):
            return [thaw(v) for v in o]
        return o

    for sec, tab in thaw(rig.extras).items():
        if isinstance(tab, dict) and isinstance(doc.get(sec), dict):
            doc[sec].update(tab)
        else:
            doc[sec] = tab
    return doc


def dumps_rig(rig: Rig) -> str:
    """Canonical TOML text of a rig; ``loads_rig(dumps_rig(r)) == r``."""
    return dumps_toml(rig_to_dict(rig))


def rig_digest(rig: Rig) -> str:
    """Short content hash identifying a rig version (sha256 of the canonical TOML)."""
    return hashlib.sha256(dumps_rig(rig).encode()).hexdigest()[:16]


def with_values(rig: Rig, updates: Mapping[str, Any]) -> Rig:
    """A new rig with dotted keys replaced (``{"tip.mass": 0.13}``), validated again."""
    doc = rig_to_dict(rig)
    for dotted, value in updates.items():
        sec, _, key = dotted.partition(".")
        if not key:
            raise RigError(dotted, value, "must be a dotted key 'table.key'")
        tab = doc.setdefault(sec, {})
        if not isinstance(tab, dict):
            raise RigError(sec, tab, f"is not a table, so {dotted!r} cannot be set")
        tab[key] = value
    return parse_rig(doc)
