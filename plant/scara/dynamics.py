"""Rigid-body dynamics of the SCARA "Chula 2" by Lagrange, physics-notes.md §5 (5.3).

τ = D(q) q̈ + h(q, q̇) + g(q) with q = [θ₁, θ₂, d₃] (rad, rad, m) and
τ = [τ₁, τ₂, f₃] (N m, N m, N):

- D = [[A + C + 2Bc₂, C + Bc₂, 0], [C + Bc₂, C, 0], [0, 0, m₃]]
- h = [−Bs₂(2θ̇₁θ̇₂ + θ̇₂²), Bs₂θ̇₁², 0]
- g = [0, 0, m₃g]

with the lumped constants

- A = I₁ + m_l1 l_c1² + (m₁ + m_l2 + m₂ + m₃) l₁²
- B = l₁ (m_l2 l_c2 + (m₂ + m₃) l₂)
- C = I₂ + I₃ + m_l2 l_c2² + (m₂ + m₃) l₂²

The quill m₃ rides on link 2, so it enters A, B and C (physics-notes.md §6
S6); τ₂ carries +Bs₂θ̇₁², not θ̇₂² (§6 S4, S5); d₃ is positive up so
f₃ = m₃(d̈₃ + g) (§6 S7). Link centres of gravity are at l_c, not l (§6 S9).
For the spec rig A = 9.637, B = 2.520, C = 1.3333 kg m².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plant.errors import InputError
from plant.rig import ScaraRig

__all__ = ["ScaraParams", "scara_params", "mass_matrix", "coriolis_matrix", "bias", "gravity",
           "inverse_dynamics", "forward_dynamics", "energy"]


@dataclass(frozen=True)
class ScaraParams:
    """Lumped dynamic constants of (5.3).

    Attributes
    ----------
    A, B, C : float
        kg m², as in the module docstring (payload included).
    m3 : float
        Mass moving along z: quill plus payload, kg.
    gravity : float
        m/s², acting along −z on joint 3 only.
    payload : float
        The payload part of ``m3``, kg (kept for the record).

    The kinetic energy ½q̇ᵀDq̇ and the potential m₃gd₃ need nothing else: the
    link data are folded into A, B and C.
    """

    A: float
    B: float
    C: float
    m3: float
    gravity: float
    payload: float = 0.0


def scara_params(rig: ScaraRig, payload: float = 0.0) -> ScaraParams:
    """Build (5.3)'s constants from a rig.

    Parameters
    ----------
    rig : ScaraRig
    payload : float
        Point mass at the end effector, kg. It rides on the quill on the
        joint-3 axis, so it adds to m₃ in A, B, C and in f₃ = m₃(d̈₃ + g),
        with no inertia of its own about that axis.
    """
    if not (math.isfinite(payload) and payload >= 0.0):
        raise InputError(f"payload = {payload!r}: must be a finite mass >= 0 kg")
    l1, l2, q3 = rig.link1, rig.link2, rig.link3
    m3 = q3.mass + payload
    A = l1.inertia + l1.mass * l1.com**2 + (l1.end_mass + l2.mass + l2.end_mass + m3) * l1.length**2
    B = l1.length * (l2.mass * l2.com + (l2.end_mass + m3) * l2.length)
    C = l2.inertia + q3.inertia + l2.mass * l2.com**2 + (l2.end_mass + m3) * l2.length**2
    return ScaraParams(A=A, B=B, C=C, m3=m3, gravity=rig.gravity, payload=payload)


def _vec(v: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(v, dtype=float).reshape(3)


def mass_matrix(q: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """D(q) of (5.3), shape (3, 3); kg m² (joints 1–2), kg (joint 3). Symmetric positive definite."""
    c2 = math.cos(_vec(q)[1])
    d12 = p.C + p.B * c2
    return np.array([[p.A + p.C + 2.0 * p.B * c2, d12, 0.0], [d12, p.C, 0.0], [0.0, 0.0, p.m3]])


def coriolis_matrix(q: ArrayLike, qd: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """Christoffel Coriolis matrix C(q, q̇) with h = C q̇, shape (3, 3).

    C = Bs₂ [[−θ̇₂, −(θ̇₁ + θ̇₂), 0], [θ̇₁, 0, 0], [0, 0, 0]]; with this choice
    Ḋ − 2C is skew-symmetric (passivity).
    """
    s = p.B * math.sin(_vec(q)[1])
    w1, w2, _ = _vec(qd)
    return s * np.array([[-w2, -(w1 + w2), 0.0], [w1, 0.0, 0.0], [0.0, 0.0, 0.0]])


def bias(q: ArrayLike, qd: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """Coriolis and centrifugal terms h(q, q̇) of (5.3), shape (3,), N m, N m, N.

    h = [−Bs₂(2θ̇₁θ̇₂ + θ̇₂²), +Bs₂θ̇₁², 0] (θ̇₁², physics-notes.md §6 S4).
    """
    s = p.B * math.sin(_vec(q)[1])
    w1, w2, _ = _vec(qd)
    return np.array([-s * (2.0 * w1 * w2 + w2 * w2), s * w1 * w1, 0.0])


def gravity(q: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """Gravity load g(q) = [0, 0, m₃g], shape (3,); the joint axes are vertical (§6 S7)."""
    return np.array([0.0, 0.0, p.m3 * p.gravity])


def inverse_dynamics(q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """Joint efforts τ = D q̈ + h + g of (5.3).

    Parameters
    ----------
    q, qd, qdd : array_like, shape (3,)
        Positions (rad, rad, m), velocities (/s) and accelerations (/s²).

    Returns
    -------
    ndarray, shape (3,)
        [τ₁, τ₂, f₃], N m, N m, N.
    """
    return mass_matrix(q, p) @ _vec(qdd) + bias(q, qd, p) + gravity(q, p)


def forward_dynamics(q: ArrayLike, qd: ArrayLike, tau: ArrayLike, p: ScaraParams) -> NDArray[np.float64]:
    """Accelerations q̈ = D⁻¹(τ − h − g), shape (3,), rad/s², rad/s², m/s²."""
    return np.linalg.solve(mass_matrix(q, p), _vec(tau) - bias(q, qd, p) - gravity(q, p))


def energy(q: ArrayLike, qd: ArrayLike, p: ScaraParams) -> float:
    """Total mechanical energy E = ½q̇ᵀD(q)q̇ + m₃gd₃, J (potential zero at d₃ = 0)."""
    qd = _vec(qd)
    return 0.5 * float(qd @ mass_matrix(q, p) @ qd) + p.m3 * p.gravity * float(_vec(q)[2])
