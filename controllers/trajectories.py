"""Setpoints: validation, steps and quintic moves, planned within joint and torque limits.

Everything here is a pure function of the time passed in (no clock). A
schedule's ``sample(t)`` gives the reference sample for the controllers'
``step`` — [θ] (1,) for the arm, [θ₁, θ₂, d₃] (3,) for the SCARA — and
``sample_full(t)`` the positions, velocities and accelerations
[r, ṙ, r̈] (3n,), which the controllers use as feed-forward when given.

Quintic point-to-point profile (zero velocity and acceleration at both
ends), τ = (t − t₀)/T ∈ [0, 1]:

    s = 10τ³ − 15τ⁴ + 6τ⁵,   max ṡ = 1.875/T,   max |s̈| = 5.7735/T²

A target outside the rig's limits is refused (:class:`SetpointError`,
naming the field, value and limit), never clipped. Planned moves check the
peak torque of the whole move with the inverse dynamics
(physics-notes.md §5 (5.3); the arm's rigid inertia J_T) and stretch the
duration until it stays within ``TORQUE_SHARE`` of the limits; the rest is
left to the feedback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from plant.errors import InputError
from plant.rig import FlexArmRig, Rig, ScaraRig
from plant.scara.dynamics import scara_params
from plant.scara.kinematics import UnreachableError, inverse

MAX_DURATION = 600.0           # s, longest move accepted
TORQUE_SHARE = {"flexible_arm": 0.5, "scara": 0.8}
_S_DD_MAX = 10.0 / math.sqrt(3.0)   # max |s̈| · T² of the quintic
_GRID = 201                    # samples of a planned move checked for limits and torque
_SINGULAR_S2 = 1e-3            # |sin θ₂| below this: stretched/folded arm, refused


class SetpointError(InputError):
    """A setpoint outside its rule: ``field``, ``value`` and ``rule``."""

    def __init__(self, field: str, value: Any, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {value!r}: {rule}")


# --------------------------------------------------------------------------- validation
def _number(field: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
        raise SetpointError(field, v, "must be a finite number")
    return float(v)


def arm_theta_limits(rig: FlexArmRig) -> tuple[float, float]:
    """θ limits (rad): the rig file's optional ``[limits] theta = [min, max]``, else ±π."""
    lim = (rig.extras.get("limits") or {}).get("theta") if hasattr(rig, "extras") else None
    if lim is None:
        return -math.pi, math.pi
    return float(lim[0]), float(lim[1])


def _duration(v: Any) -> float | None:
    if v is None:
        return None
    d = _number("duration", v)
    if not 0.0 <= d <= MAX_DURATION:
        raise SetpointError("duration", v, f"must be between 0 (a step) and {MAX_DURATION:g} s")
    return d


def validate_arm_setpoint(rig: FlexArmRig, theta: Any, duration: Any = None) -> float:
    """Check a hub-angle target θ (rad) and a move duration (s); return θ.

    Raises
    ------
    SetpointError
        θ not a finite number or outside ``arm_theta_limits``; duration not
        in [0, MAX_DURATION].
    """
    th = _number("theta", theta)
    lo, hi = arm_theta_limits(rig)
    if not lo <= th <= hi:
        raise SetpointError("theta", theta, f"outside the hub-angle limits [{lo:.4g}, {hi:.4g}] rad")
    _duration(duration)
    return th


def scara_joint_limits(rig: ScaraRig) -> dict[str, tuple[float, float]]:
    """Joint limits (rad, rad, m): ``rig.limits`` and 0 ≤ d₃ ≤ stroke."""
    return {"theta1": tuple(rig.limits.theta1), "theta2": tuple(rig.limits.theta2), "d3": (0.0, rig.link3.stroke)}


def validate_scara_setpoint(rig: ScaraRig, joints: Any = None, xyz: Any = None, duration: Any = None,
                            q_ref: Any = None) -> np.ndarray:
    """Check a SCARA target, joints [θ₁, θ₂, d₃] or Cartesian [x, y, z] (m); return joints (3,).

    A Cartesian target goes through the inverse kinematics (the elbow inside
    the limits, closest to ``q_ref`` when given). Raises
    :class:`SetpointError` or :class:`~plant.scara.kinematics.UnreachableError`
    (outside the 270°/180° sweep, out of reach, d₃ off the stroke).
    """
    if (joints is None) == (xyz is None):
        raise SetpointError("target", {"joints": joints, "xyz": xyz}, "give exactly one of joints or xyz")
    _duration(duration)
    field_name, v = ("joints", joints) if joints is not None else ("xyz", xyz)
    if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != 3:
        raise SetpointError(field_name, v, "must be three numbers" + (" [theta1, theta2, d3]" if joints is not None
                                                                      else " [x, y, z] in m"))
    vals = np.array([_number(f"{field_name}[{i}]", e) for i, e in enumerate(v)])
    if joints is not None:
        for (name, (lo, hi)), val in zip(scara_joint_limits(rig).items(), vals):
            if not lo <= val <= hi:
                unit = "m" if name == "d3" else "rad"
                raise SetpointError(f"joints.{name}", float(val), f"outside the limits [{lo:.4g}, {hi:.4g}] {unit}")
        return vals
    return inverse(rig, vals, q_ref=q_ref)


# --------------------------------------------------------------------------- profiles
def quintic(tau: float) -> tuple[float, float, float]:
    """(s, ds/dτ, d²s/dτ²) of the quintic blend at τ, clamped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * t2 * (1.0 - tau) ** 2, \
        60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)


class Schedule:
    """Base of the reference generators: ``sample(t)`` (n,), ``sample_full(t)`` (3n,).

    Subclasses provide ``n`` (1 arm, 3 SCARA), ``t0`` and ``duration`` (s).
    """

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def sample(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        full = self.sample_full(t)
        if out is None:
            return full[:self.n].copy()
        out[:] = full[:self.n]
        return out

    def sample_full(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class Hold(Schedule):
    """A constant reference."""

    value: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "value", np.atleast_1d(np.asarray(self.value, dtype=float)))
        for k, v in (("n", self.value.shape[0]), ("t0", 0.0), ("duration", 0.0)):
            object.__setattr__(self, k, v)

    def sample_full(self, t, out=None):
        out = np.zeros(3 * self.n) if out is None else out
        out[:] = 0.0
        out[:self.n] = self.value
        return out


@dataclass(frozen=True, eq=False)
class Move(Schedule):
    """Step (duration 0) or quintic move from ``start`` to ``target``, component-wise."""

    start: np.ndarray
    target: np.ndarray
    t0: float = 0.0
    duration: float = 0.0
    stretched: bool = False   # the planner lengthened the requested duration

    def __post_init__(self):
        for k in ("start", "target"):
            object.__setattr__(self, k, np.atleast_1d(np.asarray(getattr(self, k), dtype=float)))
        object.__setattr__(self, "n", self.start.shape[0])

    def sample_full(self, t, out=None):
        n, T = self.n, self.duration
        out = np.zeros(3 * n) if out is None else out
        if T <= 0.0:
            out[:] = 0.0
            out[:n] = self.target if t >= self.t0 else self.start
            return out
        s, ds, dds = quintic((t - self.t0) / T)
        d = self.target - self.start
        out[:n] = self.start + d * s
        out[n:2 * n] = d * (ds / T)
        out[2 * n:] = d * (dds / (T * T))
        return out


@dataclass(frozen=True, eq=False)
class CartesianMove(Schedule):
    """Straight line p₀ → p₁ (m) with a quintic along it; joint reference by the IK.

    The elbow (sign of θ₂) is that of the start pose and stays fixed; the
    planner has checked every point of the line against the joint limits.
    ``sample_full`` gives q, q̇ = J⁻¹ṗ, q̈ = J⁻¹(p̈ − J̇q̇).
    """

    rig: ScaraRig
    p_start: np.ndarray
    p_end: np.ndarray
    t0: float
    duration: float
    elbow: int
    theta1_path: np.ndarray = field(repr=False)   # θ₁ on the planning grid (branch choice)
    stretched: bool = False
    n: int = 3

    def sample_full(self, t, out=None):
        out = np.zeros(9) if out is None else out
        T = self.duration
        s, ds, dds = quintic((t - self.t0) / T) if T > 0 else (float(t >= self.t0), 0.0, 0.0)
        d = self.p_end - self.p_start
        p = self.p_start + d * s
        pd, pdd = d * (ds / T if T > 0 else 0.0), d * (dds / (T * T) if T > 0 else 0.0)
        a1, a2 = self.rig.link1.length, self.rig.link2.length
        x, y = p[0], p[1]
        c2 = min(1.0, max(-1.0, (x * x + y * y - a1 * a1 - a2 * a2) / (2 * a1 * a2)))
        s2 = self.elbow * math.sqrt(1.0 - c2 * c2)
        t2 = math.atan2(s2, c2)
        t1 = math.atan2(y, x) - math.atan2(a2 * s2, a1 + a2 * c2)
        guess = np.interp(min(max(s, 0.0), 1.0), np.linspace(0, 1, self.theta1_path.size), self.theta1_path)
        t1 += 2 * math.pi * round((guess - t1) / (2 * math.pi))
        c1, s1, c12, s12 = math.cos(t1), math.sin(t1), math.cos(t1 + t2), math.sin(t1 + t2)
        det = a1 * a2 * s2
        # J⁻¹ of the planar part, J = [[−a₁s₁ − a₂s₁₂, −a₂s₁₂], [a₁c₁ + a₂c₁₂, a₂c₁₂]]
        w1 = (a2 * c12 * pd[0] + a2 * s12 * pd[1]) / det
        w2 = (-(a1 * c1 + a2 * c12) * pd[0] - (a1 * s1 + a2 * s12) * pd[1]) / det
        w12 = w1 + w2
        bx = pdd[0] + a1 * c1 * w1 * w1 + a2 * c12 * w12 * w12   # p̈ − J̇q̇
        by = pdd[1] + a1 * s1 * w1 * w1 + a2 * s12 * w12 * w12
        out[:] = (t1, t2, p[2], w1, w2, pd[2],
                  (a2 * c12 * bx + a2 * s12 * by) / det,
                  (-(a1 * c1 + a2 * c12) * bx - (a1 * s1 + a2 * s12) * by) / det, pdd[2])
        return out


@dataclass(frozen=True, eq=False)
class Chain(Schedule):
    """Schedules one after another (each keeps its own t0); the last one holds."""

    parts: tuple[Schedule, ...]

    def __post_init__(self):
        object.__setattr__(self, "n", self.parts[0].n)
        object.__setattr__(self, "t0", self.parts[0].t0)
        object.__setattr__(self, "duration", self.parts[-1].t_end - self.parts[0].t0)

    def sample_full(self, t, out=None):
        part = self.parts[0]
        for p in self.parts:
            if t >= p.t0:
                part = p
        return part.sample_full(t, out)


# --------------------------------------------------------------------------- planning
def plan_arm_move(rig: FlexArmRig, start: float, target: float, t0: float = 0.0,
                  duration: float | None = None) -> Move:
    """A θ move start → target (rad); duration 0 is a step, None the shortest within the torque share.

    The rigid-body torque J_T s̈ ΔθT⁻² of the quintic is kept within
    ``TORQUE_SHARE["flexible_arm"]`` of the motor's peak torque; a shorter
    requested duration is stretched (``Move.stretched``).
    """
    th = validate_arm_setpoint(rig, target, duration)
    d = _duration(duration)
    if d == 0.0:
        return Move(np.array([start]), np.array([th]), t0, 0.0)
    from plant.flexarm.model import arm_model

    J = arm_model(rig).J_T
    budget = TORQUE_SHARE["flexible_arm"] * rig.motor.peak_torque
    T_min = math.sqrt(_S_DD_MAX * abs(th - start) * J / budget)
    T = max(T_min, 1e-3) if d is None else max(d, T_min)
    return Move(np.array([start]), np.array([th]), t0, T, stretched=d is not None and T > d)


def _scara_torques(rig: ScaraRig, Q: np.ndarray) -> np.ndarray:
    """|τ| (n, 3) of rows Q = [q, q̇, q̈] (n, 9) by (5.3), vectorised."""
    p = scara_params(rig)
    c2, s2 = np.cos(Q[:, 1]), np.sin(Q[:, 1])
    w1, w2, a1, a2, a3 = Q[:, 3], Q[:, 4], Q[:, 6], Q[:, 7], Q[:, 8]
    d12 = p.C + p.B * c2
    tau1 = (p.A + p.C + 2 * p.B * c2) * a1 + d12 * a2 - p.B * s2 * (2 * w1 * w2 + w2 * w2)
    tau2 = d12 * a1 + p.C * a2 + p.B * s2 * w1 * w1
    f3 = p.m3 * (a3 + p.gravity)
    return np.abs(np.stack([tau1, tau2, f3], axis=1))


def _fit_duration(rig: ScaraRig, make, d: float | None) -> tuple[Schedule, bool]:
    """The shortest duration ≥ d (any, when d is None) whose peak torque is within the share.

    Along a fixed path every dynamic term (D q̈ and the Coriolis terms in
    q̇²) scales as T⁻², only m₃g does not: one probe gives the duration at
    which the worst joint meets its share exactly.
    """
    lim = np.array([rig.limits.tau1, rig.limits.tau2, rig.limits.f3]) * TORQUE_SHARE["scara"]
    static = np.array([0.0, 0.0, scara_params(rig).m3 * rig.gravity])
    if np.any(lim <= static):
        raise SetpointError("limits.f3", rig.limits.f3, "leaves no force to move the quill after holding its weight")

    def peak_ratio(T: float) -> tuple[Schedule, float]:
        sched = make(T)
        ts = sched.t0 + np.linspace(0.0, T, _GRID)
        tau = _scara_torques(rig, np.array([sched.sample_full(t) for t in ts])).max(axis=0)
        return sched, float(np.max((tau - static) / (lim - static)))

    T = 1.0 if d is None else d
    sched, r = peak_ratio(T)
    T_fit = T * math.sqrt(max(r, 0.0))
    T_new = max(T_fit, 10 * rig.sampling.period) if d is None else max(d, T_fit)
    for _ in range(4):  # rounding only: the scaling is exact
        sched, r = peak_ratio(T_new)
        if r <= 1.0 + 1e-9:
            break
        T_new *= math.sqrt(r) * (1.0 + 1e-9)
    return sched, d is not None and T_new > d


def plan_joint_move(rig: ScaraRig, q_start, q_target, t0: float = 0.0, duration: float | None = None) -> Move:
    """A joint-space quintic move within the joint limits and the torque share.

    Duration 0 is a step; None the shortest move whose peak torque (inverse
    dynamics over the whole move) stays within ``TORQUE_SHARE["scara"]`` of
    each limit; a shorter requested duration is stretched.
    """
    qt = validate_scara_setpoint(rig, joints=list(np.asarray(q_target, dtype=float)), duration=duration)
    qs = validate_scara_setpoint(rig, joints=list(np.asarray(q_start, dtype=float)))
    d = _duration(duration)
    if d == 0.0:
        return Move(qs, qt, t0, 0.0)
    if np.allclose(qs, qt):
        return Move(qs, qt, t0, d or 0.0)
    sched, stretched = _fit_duration(rig, lambda T: Move(qs, qt, t0, T), d)
    return Move(qs, qt, t0, sched.duration, stretched=stretched)


def plan_cartesian_move(rig: ScaraRig, p_start, p_end, t0: float = 0.0, duration: float | None = None,
                        q_start=None) -> CartesianMove:
    """A straight-line move p_start → p_end (m) in the base frame, checked point by point.

    Every point of the line must have an IK solution with the start's elbow
    inside the joint limits (else :class:`UnreachableError` naming the
    point), away from the stretched/folded singularity; then the duration is
    fitted to the torque share as in :func:`plan_joint_move`.
    """
    _duration(duration)
    p0 = np.array([_number(f"p_start[{i}]", v) for i, v in enumerate(p_start)])
    p1 = np.array([_number(f"xyz[{i}]", v) for i, v in enumerate(p_end)])
    q0 = inverse(rig, p0, q_ref=q_start)
    elbow = 1 if q0[1] >= 0 else -1
    path, q = [], q0
    for s in np.linspace(0.0, 1.0, _GRID):
        p = p0 + (p1 - p0) * s
        try:
            q = inverse(rig, p, elbow=elbow, q_ref=q)
        except UnreachableError as exc:
            raise UnreachableError(f"the straight line to {p1.round(4).tolist()} m leaves the workspace at "
                                   f"{p.round(4).tolist()} m: {exc}", tuple(map(float, p)), exc.violated) from None
        if abs(math.sin(q[1])) < _SINGULAR_S2:
            raise UnreachableError(f"the straight line to {p1.round(4).tolist()} m passes through the "
                                   f"stretched-arm singularity at {p.round(4).tolist()} m", tuple(map(float, p)),
                                   ("reach",))
        path.append(q[0])
    th1 = np.array(path)
    d = _duration(duration)
    make = lambda T: CartesianMove(rig, p0, p1, t0, T, elbow, th1)  # noqa: E731
    if d == 0.0 or np.allclose(p0, p1):
        return make(d or 0.0)
    sched, stretched = _fit_duration(rig, make, d)
    return CartesianMove(rig, p0, p1, t0, sched.duration, elbow, th1, stretched=stretched)


def cartesian_path(rig: ScaraRig, points: Sequence[Sequence[float]], t0: float = 0.0,
                   durations: Sequence[float | None] | float | None = None, q_start=None) -> Chain:
    """Straight segments through ``points`` (m), one after another (e.g. a square)."""
    pts = [np.asarray(p, dtype=float) for p in points]
    if len(pts) < 2:
        raise SetpointError("points", points, "need at least two points")
    ds = durations if isinstance(durations, (list, tuple)) else [durations] * (len(pts) - 1)
    if len(ds) != len(pts) - 1:
        raise SetpointError("durations", durations, f"need one duration per segment ({len(pts) - 1})")
    parts, t, q = [], t0, q_start
    for a, b, d in zip(pts[:-1], pts[1:], ds):
        seg = plan_cartesian_move(rig, a, b, t, d, q_start=q)
        parts.append(seg)
        t = seg.t_end
        q = seg.sample_full(seg.t_end)[:3]
    return Chain(tuple(parts))


def plan_move(rig: Rig, start, *, theta=None, joints=None, xyz=None, t0: float = 0.0,
              duration: float | None = None) -> Schedule:
    """One entry point for a REST-style setpoint: validate, then plan from ``start``."""
    if isinstance(rig, FlexArmRig):
        if joints is not None or xyz is not None:
            raise SetpointError("target", joints if joints is not None else xyz, "the flexible arm takes theta")
        return plan_arm_move(rig, float(np.atleast_1d(start)[0]), theta, t0, duration)
    if theta is not None:
        raise SetpointError("theta", theta, "the SCARA takes joints or xyz")
    if xyz is not None:
        from plant.scara.kinematics import forward

        return plan_cartesian_move(rig, forward(rig, start), xyz, t0, duration, q_start=start)
    return plan_joint_move(rig, start, validate_scara_setpoint(rig, joints=joints, duration=duration), t0, duration)
