"""The flexible arm as the controllers see it: discrete linear model and measurement.

State x = [θ, q₁..q_N, θ̇, q̇₁..q̇_N] (2N + 2,), for N = 2 the seed's
(θ, q₁, q₂, θ̇, q̇₁, q̇₂) (physics-notes.md §1 (1.10)), input τ (N m).
ZOH discretisation at the rig's period h: x(k+1) = A x(k) + B u(k).

The estimators are fed the seed's measurement z = [θ, q̂₁..q̂_N, θ̇]
(N + 2,) — the thesis's y = [θ, q₁, q₂, θ̇], which is why its L is 6×4
(physics-notes.md §7) — with q̂ = C_ε⁺ε the least-squares modal
coordinates from the strains (§4). In the N-mode model z = C x exactly,
and z = Y y is one constant matrix applied to the driver's
y = [θ, θ̇, ε₁..ε_k].

Noise of z, from the rig's ``[sensors]``: encoder quantisation
Δ²/12 on θ (Δ = 2π/counts), tach_noise² on θ̇ and strain_noise²·(C_εᵀC_ε)⁻¹
on q̂ (white, independent gauges). A variance that the file sets to zero
is floored (``_VAR_FLOOR``) so R stays ≻ 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from controllers.base import GainError
from plant.flexarm.model import arm_model, discretize, linearize
from plant.flexarm.strain import strain_inverse
from plant.rig import FlexArmRig

# Smallest variance of θ (rad²), q̂ (m²) and θ̇ ((rad/s)²): a noise-free
# channel would make R singular, and no sensor is truly perfect.
_VAR_FLOOR = (1e-14, 1e-16, 1e-10)


@dataclass(frozen=True, eq=False)
class ArmDesignModel:
    """Discrete model and measurement map of one rig (immutable).

    Attributes
    ----------
    A : (n, n) ZOH state matrix, n = 2N + 2
    B : (n, 1) ZOH input matrix, per N m
    C : (N + 2, n) z = C x, rows θ, q₁..q_N, θ̇
    Y : (N + 2, 2 + k) z = Y y from the driver's y = [θ, θ̇, ε₁..ε_k]
    Rz : (N + 2, N + 2) covariance of z from the rig's sensors
    pinv : (N, k) C_ε⁺, m
    tip : (n,) u(L) = tip · x, the tip deflection φ(L)·q, m
    Mqq : (N, N) modal mass, kg (the elastic kinetic energy is ½ q̇ᵀ M_qq q̇)
    length : beam length L, m
    J_T : total rigid inertia about the joint, kg m²
    h : sample time, s
    u_max : torque limit (the motor's peak torque), N m
    n_modes : N
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Y: np.ndarray
    Rz: np.ndarray
    pinv: np.ndarray
    tip: np.ndarray
    Mqq: np.ndarray
    length: float
    J_T: float
    h: float
    u_max: float
    n_modes: int

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def state_names(self) -> list[str]:
        N = self.n_modes
        q = [f"q{i + 1}" for i in range(N)]
        return ["theta", *q, "theta_dot", *(f"{s}_dot" for s in q)]

    @property
    def measurement_names(self) -> list[str]:
        return ["theta", *(f"q{i + 1}" for i in range(self.n_modes)), "theta_dot"]


def arm_design_model(rig: FlexArmRig) -> ArmDesignModel:
    """The design model of ``rig`` (cached: rigs are immutable).

    Built on the rig's nominal structure (``rig.model``, chosen once by
    ``plant.flexarm.structure``: by default 2 pinned-free modes, whose hub-free
    frequencies are the continuum's), the same model ``modes``, ``identify``,
    ``analyze`` and the simulated driver use.
    """
    if not isinstance(rig, FlexArmRig):
        raise GainError("rig", getattr(rig, "name", rig), "must be a flexible-arm rig")
    return _cached(rig)


@lru_cache(maxsize=16)
def _cached(rig: FlexArmRig) -> ArmDesignModel:
    m = arm_model(rig)
    N, k = m.n_modes, m.C_eps.shape[0]
    if k < N:
        raise GainError("gauges.positions", list(rig.gauges.positions),
                        f"{k} gauges cannot resolve {N} modes; the estimators need at least as many gauges as modes")
    Ac, Bc = linearize(m)
    h = rig.sampling.period
    A, B = discretize(Ac, Bc, h)
    n = A.shape[0]
    C = np.zeros((N + 2, n))
    C[0, 0] = 1.0
    C[1:N + 1, 1:N + 1] = np.eye(N)
    C[N + 1, N + 1] = 1.0
    inv = strain_inverse(m.C_eps)
    Y = np.zeros((N + 2, 2 + k))
    Y[0, 0] = 1.0
    Y[1:N + 1, 2:] = inv.pinv
    Y[N + 1, 1] = 1.0
    s = rig.sensors
    Rz = np.zeros((N + 2, N + 2))
    Rz[0, 0] = max(s.encoder_step**2 / 12.0, _VAR_FLOOR[0])
    Rz[1:N + 1, 1:N + 1] = s.strain_noise**2 * inv.cov_unit + _VAR_FLOOR[1] * np.eye(N)
    Rz[N + 1, N + 1] = max(s.tach_noise**2, _VAR_FLOOR[2])
    tip = np.zeros(n)
    tip[1:N + 1] = m.modes.shape(m.length)[:, 0]
    Mqq = np.array(m.Mqq)
    for a in (A, B, C, Y, Rz, inv.pinv, tip, Mqq):
        a.setflags(write=False)
    return ArmDesignModel(A=A, B=B, C=C, Y=Y, Rz=Rz, pinv=inv.pinv, tip=tip, Mqq=Mqq, length=float(m.length),
                          J_T=float(m.J_T), h=h,
                          u_max=float(rig.motor.peak_torque), n_modes=N)
