"""Setpoints: validated in the web process, run in the loop as a picklable reference.

A request body (``PUT /api/experiments/{id}/setpoint``) becomes a
:class:`Reference`: a step, or for ``duration > 0`` a quintic move
(s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, zero velocity and acceleration at both ends) from
the reference in force when the loop applies it. SCARA Cartesian targets are
turned into joints by the inverse kinematics here, so the loop only ever
interpolates joint values.

The loop calls ``begin(t, current)`` once, between two cycles, then
``sample(t, out)`` every cycle (no allocation).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from plant.errors import InputError
from plant.rig import Rig

MAX_DURATION = 60.0  # s


class Reference:
    """Step (duration 0) or quintic move to ``target``; shape (1,) arm, (3,) SCARA."""

    def __init__(self, target: np.ndarray, duration: float = 0.0):
        self.target = np.array(target, dtype=float)
        self.duration = float(duration)
        self.start = self.target.copy()
        self.t_begin = 0.0

    def begin(self, t: float, current: np.ndarray) -> None:
        self.t_begin = t
        self.start = np.array(current, dtype=float)

    def sample(self, t: float, out: np.ndarray) -> None:
        if self.duration <= 0.0 or t >= self.t_begin + self.duration:
            out[:] = self.target
            return
        tau = max(0.0, (t - self.t_begin) / self.duration)
        s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        for i in range(out.shape[0]):
            out[i] = self.start[i] + (self.target[i] - self.start[i]) * s

    def __repr__(self) -> str:
        return f"Reference(target={self.target.tolist()}, duration={self.duration})"


def _finite(field: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SetpointError(field, v, "must be a finite number")
    return float(v)


class SetpointError(InputError):
    """A setpoint outside its rule: ``field``, ``value`` and ``rule`` for the 422."""

    def __init__(self, field: str, value: Any, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {value!r}: {rule}")


def arm_limits(rig: Rig) -> tuple[float, float]:
    from server.loop import soft_limits

    lo, hi = soft_limits(rig)[0]
    return float(lo), float(hi)


def setpoint_limits(rig: Rig) -> dict[str, list[float]]:
    """The limits a setpoint must respect, for ``GET /api/rigs`` (rad, m)."""
    if rig.kind == "flexible_arm":
        return {"theta": list(arm_limits(rig)), "duration": [0.0, MAX_DURATION]}
    lim = rig.limits
    return {"theta1": list(lim.theta1), "theta2": list(lim.theta2), "d3": [0.0, rig.link3.stroke],
            "duration": [0.0, MAX_DURATION]}


def build_reference(rig: Rig, body: dict[str, Any], current: np.ndarray | None = None) -> tuple[Reference, dict]:
    """Validate a setpoint request and build its reference.

    ``body`` keys: arm ``theta``; SCARA ``theta1, theta2, d3`` or ``x, y, z``;
    optional ``duration`` (s, 0 = step). ``current`` (SCARA joints) picks the
    IK branch closest to the current pose. Returns (reference, payload for the
    event log). Raises :class:`SetpointError` naming field, value and rule.
    """
    given = {k: v for k, v in body.items() if v is not None}
    duration = _finite("duration", given.pop("duration", 0.0))
    if not 0.0 <= duration <= MAX_DURATION:
        raise SetpointError("duration", duration, f"must be between 0 and {MAX_DURATION:g} s")
    if rig.kind == "flexible_arm":
        extra = set(given) - {"theta"}
        if extra or "theta" not in given:
            raise SetpointError(sorted(extra)[0] if extra else "theta", given.get(sorted(extra)[0]) if extra else None,
                                "a flexible-arm setpoint is {\"theta\": rad} with an optional duration")
        theta = _finite("theta", given["theta"])
        lo, hi = arm_limits(rig)
        if not lo <= theta <= hi:
            raise SetpointError("theta", theta, f"must be within the soft limits [{lo:.4g}, {hi:.4g}] rad")
        return Reference(np.array([theta]), duration), {"theta": theta, "duration": duration}
    joints, cart = {"theta1", "theta2", "d3"}, {"x", "y", "z"}
    keys = set(given)
    if keys == joints:
        q = np.array([_finite(k, given[k]) for k in ("theta1", "theta2", "d3")])
        payload: dict[str, Any] = {"theta1": q[0], "theta2": q[1], "d3": q[2]}
    elif keys == cart:
        from plant.scara.kinematics import inverse

        p = np.array([_finite(k, given[k]) for k in ("x", "y", "z")])
        try:
            q = inverse(rig, p, q_ref=current)
        except InputError as exc:
            raise SetpointError("x, y, z", p.tolist(), str(exc)) from None
        payload = {"x": p[0], "y": p[1], "z": p[2], "theta1": q[0], "theta2": q[1], "d3": q[2]}
    else:
        bad = sorted(keys - joints - cart) or sorted(keys)
        raise SetpointError(bad[0] if bad else "theta1", given.get(bad[0]) if bad else None,
                            "a SCARA setpoint is {theta1, theta2, d3} (rad, rad, m) or {x, y, z} (m), "
                            "with an optional duration")
    lim = setpoint_limits(rig)
    for name, v in zip(("theta1", "theta2", "d3"), q):
        lo, hi = lim[name]
        if not lo <= v <= hi:
            raise SetpointError(name, float(v), f"must be within [{lo:.4g}, {hi:.4g}]")
    payload = {k: float(v) for k, v in payload.items()}
    payload["duration"] = duration
    return Reference(q, duration), payload
