"""Kinematics of the SCARA "Chula 2": forward, inverse, Jacobian, drawing frames.

Modified DH (Craig) with a₀ = 0, a₁ = ``rig.link1.length``, a₂ =
``rig.link2.length``, all α = 0, d₃ along +z₀ (up); physics-notes.md §5 and
§6 S1 (joint 3 is the prismatic d₃, not a θ₃).

Symbols: q = [θ₁, θ₂, d₃] (rad, rad, m), p = [x, y, z] (m) in the base frame,
c₁ = cos θ₁, s₁₂ = sin(θ₁ + θ₂) and so on.

Functions that take ``q`` accept any leading batch shape ``(..., 3)``; the
inverse works on one target at a time because it can fail with a message.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import InputError
from plant.rig import ScaraRig

__all__ = ["UnreachableError", "forward", "frames", "inverse", "inverse_all", "jacobian", "reach"]

# Joint-limit slack for the IK checks, rad or m: a pose taken exactly at a
# limit must survive the FK → IK round trip despite last-bit rounding.
_LIMIT_TOL = 1e-9
# Slack on |c₂| ≤ 1 for the same reason (stretched or folded arm).
_C2_TOL = 1e-12


class UnreachableError(InputError):
    """An IK target the arm cannot reach, by geometry or by joint limits.

    Attributes
    ----------
    target : tuple of float
        The requested point (x, y, z), m.
    violated : tuple of str
        The limits that rule the target out: ``"reach"``, ``"theta1"``,
        ``"theta2"`` or ``"d3"``.
    """

    def __init__(self, message: str, target: tuple[float, ...], violated: tuple[str, ...]):
        self.target, self.violated = target, violated
        super().__init__(message)


def _lengths(rig: ScaraRig) -> tuple[float, float]:
    return rig.link1.length, rig.link2.length


def forward(rig: ScaraRig, q: ArrayLike) -> NDArray[np.float64]:
    """End-effector position, physics-notes.md §5 (5.1).

    p = [a₁c₁ + a₂c₁₂, a₁s₁ + a₂s₁₂, d₃]; the tool's orientation is
    R_z(θ₁ + θ₂).

    Parameters
    ----------
    rig : ScaraRig
    q : array_like, shape (..., 3)
        Joint positions [θ₁, θ₂, d₃], rad, rad, m.

    Returns
    -------
    ndarray, shape (..., 3)
        p = [x, y, z] in the base frame, m.
    """
    q = np.asarray(q, dtype=float)
    a1, a2 = _lengths(rig)
    t1, t12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([a1 * np.cos(t1) + a2 * np.cos(t12), a1 * np.sin(t1) + a2 * np.sin(t12), q[..., 2]], axis=-1)


def frames(rig: ScaraRig, q: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Named points of the arm for drawing, each shape (3,), m, base frame.

    The links lie in the plane z = 0 of the DH frames (d₁ = 0). The quill is
    drawn as a vertical rod of length ``stroke`` through the end of link 2,
    its bottom being the tool point, so its top is at d₃ + stroke.

    Returns
    -------
    dict
        ``p_base`` (joint 1), ``p_joint2`` (end of link 1), ``p_joint3`` (end
        of link 2, where the quill axis crosses the link plane), ``p_tool``
        (= :func:`forward`), ``p_quill_top`` and ``p_quill_bottom``.
    """
    q = np.asarray(q, dtype=float).reshape(3)
    a1, _ = _lengths(rig)
    p_tool = forward(rig, q)
    p_joint2 = np.array([a1 * math.cos(q[0]), a1 * math.sin(q[0]), 0.0])
    p_joint3 = np.array([p_tool[0], p_tool[1], 0.0])
    top = p_tool + np.array([0.0, 0.0, rig.link3.stroke])
    return {"p_base": np.zeros(3), "p_joint2": p_joint2, "p_joint3": p_joint3,
            "p_tool": p_tool, "p_quill_top": top, "p_quill_bottom": p_tool.copy()}


def jacobian(rig: ScaraRig, q: ArrayLike) -> NDArray[np.float64]:
    """Linear-velocity Jacobian ṗ = J(q) q̇, the derivative of (5.1).

    J = [[−a₁s₁ − a₂s₁₂, −a₂s₁₂, 0], [a₁c₁ + a₂c₁₂, a₂c₁₂, 0], [0, 0, 1]];
    det J = a₁a₂s₂ (physics-notes.md §5), singular when the arm is stretched
    or folded.

    Parameters
    ----------
    q : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Rows x, y, z (m); columns θ₁, θ₂ (m/rad) and d₃ (m/m).
    """
    q = np.asarray(q, dtype=float)
    a1, a2 = _lengths(rig)
    t1, t12 = q[..., 0], q[..., 0] + q[..., 1]
    s1, c1, s12, c12 = np.sin(t1), np.cos(t1), np.sin(t12), np.cos(t12)
    z, o = np.zeros_like(t1), np.ones_like(t1)
    rows = [[-a1 * s1 - a2 * s12, -a2 * s12, z], [a1 * c1 + a2 * c12, a2 * c12, z], [z, z, o]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def reach(rig: ScaraRig, within_limits: bool = False) -> tuple[float, float]:
    """Reachable radius range (r_min, r_max) in the xy plane, m.

    Without limits it is |a₁ − a₂| .. a₁ + a₂. With ``within_limits`` only θ₂
    in ``rig.limits.theta2`` counts (r² = a₁² + a₂² + 2a₁a₂cos θ₂; for the
    spec rig √(a₁² + a₂²) = 0.806 .. 1.100 m, physics-notes.md §5 (5.2)).
    """
    a1, a2 = _lengths(rig)
    if not within_limits:
        return abs(a1 - a2), a1 + a2
    lo, hi = rig.limits.theta2
    # cos θ₂ over [lo, hi]: extremes at the ends or at multiples of π inside.
    cands = [math.cos(lo), math.cos(hi)]
    cands += [math.cos(k * math.pi) for k in range(math.ceil(lo / math.pi), math.floor(hi / math.pi) + 1)]
    r = [math.sqrt(max(a1 * a1 + a2 * a2 + 2 * a1 * a2 * c, 0.0)) for c in (min(cands), max(cands))]
    return r[0], r[1]


def _fmt_target(p: NDArray[np.float64]) -> str:
    return "(" + ", ".join(repr(round(float(v), 4)) for v in p) + ")"


def _solutions(rig: ScaraRig, p: NDArray[np.float64]) -> list[tuple[int, NDArray[np.float64]]]:
    """Both IK branches of (5.2) as (elbow, q), elbow = sign of s₂; raises if |c₂| > 1."""
    a1, a2 = _lengths(rig)
    x, y, z = p
    r2 = x * x + y * y
    c2 = (r2 - a1 * a1 - a2 * a2) / (2.0 * a1 * a2)
    if abs(c2) > 1.0 + _C2_TOL:
        rmin, rmax = reach(rig)
        raise UnreachableError(
            f"target {_fmt_target(p)} m is out of reach: radius {math.sqrt(r2):.3f} m, "
            f"reachable {rmin:.3f}..{rmax:.3f} m", tuple(map(float, p)), ("reach",))
    c2 = min(max(c2, -1.0), 1.0)
    out = []
    for elbow in (1, -1):
        s2 = elbow * math.sqrt(1.0 - c2 * c2)
        t2 = math.atan2(s2, c2)
        t1 = math.atan2(y, x) - math.atan2(a2 * s2, a1 + a2 * c2)
        t1 = math.atan2(math.sin(t1), math.cos(t1))  # wrap into (−π, π]
        out.append((elbow, np.array([t1, t2, z])))
    return out


def inverse_all(rig: ScaraRig, p: ArrayLike) -> NDArray[np.float64]:
    """Both IK solutions of (5.2), joint limits ignored.

    Parameters
    ----------
    p : array_like, shape (3,)
        Target [x, y, z], m.

    Returns
    -------
    ndarray, shape (2, 3)
        Row 0 the elbow +1 solution (θ₂ ≥ 0), row 1 elbow −1 (θ₂ ≤ 0);
        θ₁, θ₂ in (−π, π], d₃ = z. At s₂ = 0 the rows coincide.

    Raises
    ------
    UnreachableError
        If |c₂| > 1 (the radius is outside |a₁ − a₂| .. a₁ + a₂).
    """
    p = np.asarray(p, dtype=float).reshape(3)
    return np.stack([q for _, q in _solutions(rig, p)])


def _fit_limits(rig: ScaraRig, q: NDArray[np.float64], q_ref: NDArray[np.float64] | None
                ) -> tuple[NDArray[np.float64] | None, list[tuple[str, str]]]:
    """Shift θ₁, θ₂ by multiples of 2π into the limits; return (q or None, violations)."""
    lim = rig.limits
    q = q.copy()
    bad: list[tuple[str, str]] = []
    for j, (name, (lo, hi)) in enumerate((("theta1", lim.theta1), ("theta2", lim.theta2))):
        cands = [q[j] + 2 * math.pi * k for k in (-1, 0, 1)]
        ok = [c for c in cands if lo - _LIMIT_TOL <= c <= hi + _LIMIT_TOL]
        if not ok:
            bad.append((name, f"needs {name} = {q[j]:.2f} rad, outside limits.{name} = [{lo:.3f}, {hi:.3f}]"))
            continue
        ref = 0.0 if q_ref is None else q_ref[j]
        q[j] = min(ok, key=lambda c: abs(c - ref))
    stroke = rig.link3.stroke
    if not -_LIMIT_TOL <= q[2] <= stroke + _LIMIT_TOL:
        bad.append(("d3", f"needs d3 = {q[2]:.3f} m, outside 0 <= d3 <= stroke = {stroke:.3f} m"))
    return (None if bad else q), bad


def inverse(rig: ScaraRig, p: ArrayLike, elbow: int | None = None,
            q_ref: ArrayLike | None = None) -> NDArray[np.float64]:
    """Joint positions that put the tool at ``p``, physics-notes.md §5 (5.2).

    Parameters
    ----------
    rig : ScaraRig
    p : array_like, shape (3,)
        Target [x, y, z] in the base frame, m.
    elbow : {None, +1, -1}
        +1 or −1 forces the sign of θ₂ (of s₂). None picks a solution inside
        the joint limits: the one closest to ``q_ref`` when given, else
        elbow +1 when both qualify.
    q_ref : array_like, shape (3,), optional
        Reference pose (usually the current one), rad, rad, m. Also chooses
        between θ and θ ± 2π when the limits span more than 2π.

    Returns
    -------
    ndarray, shape (3,)
        q = [θ₁, θ₂, d₃] within ``rig.limits`` and 0 ≤ d₃ ≤ stroke.

    Raises
    ------
    UnreachableError
        The radius is outside |a₁ − a₂| .. a₁ + a₂, or every allowed solution
        violates a joint limit; the message names the target, the reachable
        radius and each violated limit.
    """
    if elbow not in (None, 1, -1):
        raise InputError(f"elbow = {elbow!r}: must be None, +1 or -1")
    p = np.asarray(p, dtype=float).reshape(3)
    ref = None if q_ref is None else np.asarray(q_ref, dtype=float).reshape(3)
    sols = _solutions(rig, p)
    if elbow is not None:
        sols = [s for s in sols if s[0] == elbow]
    good, why = [], []
    for e, q in sols:
        fitted, bad = _fit_limits(rig, q, ref)
        if fitted is not None:
            good.append(fitted)
        else:
            why.append((e, bad))
    if good:
        if ref is None:
            return good[0]
        return min(good, key=lambda q: float(np.sum((q[:2] - ref[:2]) ** 2)))
    r = math.hypot(p[0], p[1])
    rmin, rmax = reach(rig)
    lmin, lmax = reach(rig, within_limits=True)
    parts = [f"elbow {e:+d} " + "; ".join(m for _, m in bad) for e, bad in why]
    violated = tuple(sorted({name for _, bad in why for name, _ in bad}))
    raise UnreachableError(
        f"target {_fmt_target(p)} m is out of reach: radius {r:.3f} m, reachable {rmin:.3f}..{rmax:.3f} m "
        f"({lmin:.3f}..{lmax:.3f} m within limits.theta2); " + "; ".join(parts),
        tuple(map(float, p)), violated)
