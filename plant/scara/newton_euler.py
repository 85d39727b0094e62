"""Recursive Newton–Euler for the SCARA "Chula 2": the independent check of (5.3).

Craig's algorithm with modified DH frames (physics-notes.md §5, "Newton–Euler
check"; ranges 0 → 2 outward and 3 → 1 inward, §6 S11). Nothing here uses the
lumped A, B, C of :mod:`plant.scara.dynamics`: each link is a rigid body built
from the rig's raw data, and the quill's load on link 2 arrives through the
force recursion, which is what makes this a cross-check of §6 S6.

Frames: {0} base, z up. {1} rotates θ₁ about z₀. {2} sits at [a₁, 0, 0] of {1}
and rotates θ₂. {3} sits at [a₂, 0, d₃] of {2}, unrotated (prismatic joint,
θ₃ = 0, §6 S1).

Bodies (composite, each in its own frame):

- link 1: body m_l1 at [l_c1, 0, 0] with I₁ about its centre (§6 S9), plus the
  joint-2 motor m₁ as a point at [l₁, 0, 0];
- link 2: body m_l2 at [l_c2, 0, 0] with I₂, plus the joint-3 motor m₂ at
  [l₂, 0, 0];
- link 3: the quill m₃ plus payload at the origin of {3}, I₃ about z₃.

The link inertias are given only about the vertical axis, so the bodies'
tensors carry them as I_zz; the other components do not enter τ for vertical
joint axes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.rig import ScaraRig

__all__ = ["rne"]

_Z = np.array([0.0, 0.0, 1.0])


def _rz(t: float) -> NDArray[np.float64]:
    """ⁱ₍ᵢ₊₁₎R for a rotation t about z (columns are frame i+1's axes in frame i)."""
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _point_inertia(m: float, r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inertia tensor of a point mass m at offset r from the reference point, kg m²."""
    return m * (float(r @ r) * np.eye(3) - np.outer(r, r))


def _composite(parts: list[tuple[float, NDArray[np.float64], NDArray[np.float64]]]
               ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Merge (mass, centre, own inertia about centre) parts into one body (mass, centre, inertia)."""
    m = sum(pm for pm, _, _ in parts)
    c = sum(pm * pc for pm, pc, _ in parts) / m
    inertia = sum(pi + _point_inertia(pm, pc - c) for pm, pc, pi in parts)
    return m, c, inertia


def _bodies(rig: ScaraRig, payload: float):
    l1, l2, q3 = rig.link1, rig.link2, rig.link3

    def izz(v: float) -> NDArray[np.float64]:
        return np.diag([0.0, 0.0, v])

    b1 = _composite([(l1.mass, np.array([l1.com, 0.0, 0.0]), izz(l1.inertia)),
                     (l1.end_mass, np.array([l1.length, 0.0, 0.0]), izz(0.0))])
    b2 = _composite([(l2.mass, np.array([l2.com, 0.0, 0.0]), izz(l2.inertia)),
                     (l2.end_mass, np.array([l2.length, 0.0, 0.0]), izz(0.0))])
    b3 = (q3.mass + payload, np.zeros(3), izz(q3.inertia))
    return [b1, b2, b3]


def rne(rig: ScaraRig, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, payload: float = 0.0,
        gravity: float | ArrayLike | None = None) -> NDArray[np.float64]:
    """Joint efforts by recursive Newton–Euler (Craig, modified DH).

    Outward, for revolute joint i+1: ω_{i+1} = Rᵀω_i + θ̇ẑ,
    ω̇_{i+1} = Rᵀω̇_i + Rᵀω_i × θ̇ẑ + θ̈ẑ; for the prismatic joint ω and ω̇ are
    only rotated. For every joint v̇_{i+1} = Rᵀ(ω̇_i × P + ω_i × (ω_i × P) + v̇_i),
    and joint 3 adds 2ω_{i+1} × ḋẑ + d̈ẑ. Gravity enters as v̇₀ = −g_vec.
    Inward: f_i = R f_{i+1} + F_i, n_i = N_i + R n_{i+1} + P_c × F_i +
    P_{i+1} × R f_{i+1}; τ_i = n_i·ẑ (f_i·ẑ for joint 3).

    Parameters
    ----------
    rig : ScaraRig
    q, qd, qdd : array_like, shape (3,)
        [θ₁, θ₂, d₃] (rad, rad, m) and their first and second time derivatives.
    payload : float
        Extra point mass on the quill, kg.
    gravity : float or array_like (3,), optional
        A number is the magnitude g (m/s²) acting along −z₀; a 3-vector is the
        gravitational acceleration in the base frame (m/s²); None uses
        ``rig.gravity``.

    Returns
    -------
    ndarray, shape (3,)
        [τ₁, τ₂, f₃], N m, N m, N.
    """
    q, qd, qdd = (np.asarray(v, dtype=float).reshape(3) for v in (q, qd, qdd))
    if gravity is None:
        gravity = rig.gravity
    g_vec = np.asarray(gravity, dtype=float)
    g_vec = np.array([0.0, 0.0, -float(g_vec)]) if g_vec.ndim == 0 else g_vec.reshape(3)

    # ⁱ₍ᵢ₊₁₎R and ⁱP₍ᵢ₊₁₎ for i = 0, 1, 2 (frame i+1 in frame i).
    R = [_rz(q[0]), _rz(q[1]), np.eye(3)]
    P = [np.zeros(3), np.array([rig.link1.length, 0.0, 0.0]), np.array([rig.link2.length, 0.0, q[2]])]
    prismatic = (False, False, True)
    bodies = _bodies(rig, payload)

    w, wd, vd = np.zeros(3), np.zeros(3), -g_vec
    F, N = [], []
    for i in range(3):
        Rt = R[i].T
        vd = Rt @ (np.cross(wd, P[i]) + np.cross(w, np.cross(w, P[i])) + vd)
        if prismatic[i]:
            w_new, wd_new = Rt @ w, Rt @ wd
            vd = vd + 2.0 * np.cross(w_new, qd[i] * _Z) + qdd[i] * _Z
        else:
            w_new = Rt @ w + qd[i] * _Z
            wd_new = Rt @ wd + np.cross(Rt @ w, qd[i] * _Z) + qdd[i] * _Z
        w, wd = w_new, wd_new
        m, pc, ic = bodies[i]
        vdc = np.cross(wd, pc) + np.cross(w, np.cross(w, pc)) + vd
        F.append(m * vdc)
        N.append(ic @ wd + np.cross(w, ic @ w))

    f, n = np.zeros(3), np.zeros(3)
    tau = np.zeros(3)
    for i in range(2, -1, -1):
        # Child quantities expressed in frame i+1 → rotate into frame i.
        if i < 2:
            Rf, Rn, Pn = R[i + 1] @ f, R[i + 1] @ n, P[i + 1]
        else:
            Rf, Rn, Pn = np.zeros(3), np.zeros(3), np.zeros(3)
        _, pc, _ = bodies[i]
        n = N[i] + Rn + np.cross(pc, F[i]) + np.cross(Pn, Rf)
        f = Rf + F[i]
        tau[i] = f @ _Z if prismatic[i] else n @ _Z
    return tau
