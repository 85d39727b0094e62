"""The flexible arm with N assumed modes: modal constants, equations of motion.

Seed 000 §2.2 eq. (1)–(16), generalised to N modes and corrected as in
physics-notes.md §1 and §6 F1–F10 (the tip body's inertia J_p enters the
rigid inertia and the rigid–flexible coupling: F3; the modal mass is full:
F4; the centrifugal softening N comes with the foreshortening stiffening G of
the same order: F5).

Symbols (SI): θ hub angle (rad), q modal coordinates (m), τ hub torque (N m).
The configuration is z = [θ, q₁..q_N], the state x = [θ, q, θ̇, q̇] (2N + 2,),
for N = 2 the seed's ordering (θ, q₁, q₂, θ̇, q̇₁, q̇₂).

Energies (1.6) with foreshortening:
    T = ½(J_T + qᵀ(N − G)q)θ̇² + θ̇ hᵀq̇ + ½ q̇ᵀ M_qq q̇,    U = ½ qᵀ K q
Equations of motion (1.7)–(1.8):
    (J_T + qᵀ(N−G)q) θ̈ + hᵀq̈ + 2θ̇ qᵀ(N−G) q̇ = τ
    h θ̈ + M_qq q̈ + (K − θ̇²(N − G)) q = 0
Linearised (1.9)–(1.10): M_L z̈ + K_L z = b τ, M_L = [[J_T, hᵀ], [h, M_qq]].

This module is the readable reference (NumPy, one state at a time). The
fixed-step simulator (``plant.flexarm.kernel``) implements the same equations
and is tested against ``derivatives`` here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from scipy.linalg import expm

from plant.flexarm.modes import ModeSet, arm_modes, _gauss
from plant.rig import FlexArmRig


@dataclass(frozen=True, eq=False)
class ArmModel:
    """Modal constants of the arm (physics-notes (1.5)); immutable.

    Attributes
    ----------
    modes : the mode set φᵢ (N modes)
    J_T : total rigid inertia about the joint, I_h + ρAL³/3 + ML² + J_p, kg m²
    h : (N,) rigid–flexible coupling ∫ρAxφᵢ + MLφᵢ(L) + J_pφᵢ'(L), kg m
    Mqq : (N, N) modal mass ∫ρAφᵢφⱼ + Mφᵢ(L)φⱼ(L) + J_pφᵢ'(L)φⱼ'(L), kg
    Nmat : (N, N) centrifugal softening ∫ρAφᵢφⱼ + Mφᵢ(L)φⱼ(L), kg
    G : (N, N) foreshortening ∫[ρA(L² − x²)/2 + ML]φᵢ'φⱼ', kg
    K : (N, N) modal stiffness ∫EIφᵢ''φⱼ'', N/m
    C_eps : (n_gauges, N) strain per modal coordinate, (t/2)φⱼ''(x_k), 1/m
    w : (N,) first moment of the modes ∫ρAφᵢ + Mφᵢ(L), kg (gravity of a tilted plane)
    m1 : first moment of the rigid arm ρAL²/2 + ML, kg m
    geometric : whether the nonlinear terms keep G (consistent second order)
    """

    modes: ModeSet
    J_T: float
    h: np.ndarray
    Mqq: np.ndarray
    Nmat: np.ndarray
    G: np.ndarray
    K: np.ndarray
    C_eps: np.ndarray
    w: np.ndarray
    m1: float
    length: float
    rho_a: float
    ei: float
    thickness: float
    hub_inertia: float
    tip_mass: float
    tip_inertia: float
    gauge_positions: tuple[float, ...]
    geometric: bool = True
    hub_damping: float = 0.0   # N m s/rad on θ: the back-EMF behind a voltage amplifier (Motor.back_emf_damping)

    @property
    def n_modes(self) -> int:
        return self.modes.n

    @property
    def n_states(self) -> int:
        return 2 * (self.modes.n + 1)

    @property
    def ML(self) -> np.ndarray:
        """Linearised mass matrix M_L, (N+1, N+1), (1.9)."""
        n = self.n_modes
        M = np.empty((n + 1, n + 1))
        M[0, 0] = self.J_T
        M[0, 1:] = M[1:, 0] = self.h
        M[1:, 1:] = self.Mqq
        return M

    @property
    def KL(self) -> np.ndarray:
        """Linearised stiffness K_L = diag(0, K), (N+1, N+1)."""
        n = self.n_modes
        K = np.zeros((n + 1, n + 1))
        K[1:, 1:] = self.K
        return K

    @property
    def DL(self) -> np.ndarray:
        """Linearised damping of the nominal model, (N+1, N+1): the hub's back-EMF b on θ, nothing else."""
        D = np.zeros((self.n_modes + 1, self.n_modes + 1))
        D[0, 0] = self.hub_damping
        return D

    @property
    def NG(self) -> np.ndarray:
        """The matrix of the nonlinear terms, N − G (or N when ``geometric`` is off)."""
        return self.Nmat - self.G if self.geometric else self.Nmat

    def clamped_frequencies_hz(self) -> np.ndarray:
        """Hub-locked frequencies, Hz: β² √(EI/(ρAL⁴)) / 2π (2.1)."""
        return self.modes.beta**2 * np.sqrt(self.ei / (self.rho_a * self.length**4)) / (2 * np.pi)


def nondimensional(rig: FlexArmRig, tip_mass: float | None = None) -> tuple[float, float, float]:
    """(μ, j, η) = (M/(ρAL), J_p/(ρAL³), I_h/(ρAL³)) of physics-notes §2."""
    rho_a, L = rig.arm.rho_a, rig.arm.length
    M = rig.tip.mass if tip_mass is None else tip_mass
    return M / (rho_a * L), rig.tip.inertia / (rho_a * L**3), rig.hub.inertia / (rho_a * L**3)


def arm_model(rig: FlexArmRig, modes: int | None = None, boundary: str | None = None,
              extra_tip_mass: float = 0.0, hub_inertia: float | None = None,
              geometric: bool = True) -> ArmModel:
    """Build the modal model of a rig (cached: rigs and models are immutable).

    Parameters
    ----------
    rig : the rig (beam, hub, tip, gauges)
    modes, boundary : override ``rig.model`` (number of modes, mode set)
    extra_tip_mass : kg added at the tip (point mass): the tip-payload effect;
        the mode shapes are recomputed with the new tip BC
    hub_inertia : override I_h, kg m² (the clamp side of a compliant drive)
    geometric : keep the foreshortening G in the nonlinear terms
    """
    n = rig.model.modes if modes is None else modes
    bnd = rig.model.boundary if boundary is None else boundary
    return _arm_model(rig, n, bnd, float(extra_tip_mass), hub_inertia, geometric)


@lru_cache(maxsize=256)
def _arm_model(rig: FlexArmRig, n: int, bnd: str, extra_tip_mass: float, hub_inertia: float | None,
               geometric: bool) -> ArmModel:
    L, rho_a, ei = rig.arm.length, rig.arm.rho_a, rig.arm.ei
    M = rig.tip.mass + extra_tip_mass
    Jp = rig.tip.inertia
    Ih = rig.hub.inertia if hub_inertia is None else hub_inertia
    mu, j = M / (rho_a * L), Jp / (rho_a * L**3)
    eta = Ih / (rho_a * L**3)
    ms = arm_modes(bnd, n, L, mu, j, eta)

    xg, wg = _gauss(max(160, 24 * n))
    x = xg * L
    wx = wg * L
    phi, dphi, ddphi = ms.shape(x, 0), ms.shape(x, 1), ms.shape(x, 2)
    phiL, dphiL = ms.shape(L, 0)[:, 0], ms.shape(L, 1)[:, 0]

    J_T = Ih + rho_a * L**3 / 3 + M * L**2 + Jp
    h = rho_a * (phi * x) @ wx + M * L * phiL + Jp * dphiL
    Nmat = rho_a * (phi * wx) @ phi.T + M * np.outer(phiL, phiL)
    Mqq = Nmat + Jp * np.outer(dphiL, dphiL)
    K = ei * (ddphi * wx) @ ddphi.T
    G = (dphi * (wx * (rho_a * (L**2 - x**2) / 2 + M * L))) @ dphi.T
    w = rho_a * phi @ wx + M * phiL
    C_eps = 0.5 * rig.arm.thickness * ms.shape(np.array(rig.gauges.positions), 2).T
    sym = lambda A: 0.5 * (A + A.T)  # noqa: E731  (quadrature leaves 1e-17 asymmetry)
    return ArmModel(
        modes=ms, J_T=J_T, h=h, Mqq=sym(Mqq), Nmat=sym(Nmat), G=sym(G), K=sym(K), C_eps=C_eps,
        w=w, m1=rho_a * L**2 / 2 + M * L, length=L, rho_a=rho_a, ei=ei,
        thickness=rig.arm.thickness, hub_inertia=Ih, tip_mass=M, tip_inertia=Jp,
        gauge_positions=tuple(rig.gauges.positions), geometric=geometric,
        hub_damping=rig.motor.back_emf_damping,
    )


# --------------------------------------------------------------------------- nonlinear
def inertia_margin(m: ArmModel) -> float:
    """Half the hub's effective inertia J_T − hᵀM_qq⁻¹h, kg m² (see ``saturate_inertia``)."""
    return 0.5 * float(m.J_T - m.h @ np.linalg.solve(m.Mqq, m.h))


@njit(cache=True, _nrt=False)
def saturate_inertia(delta: float, a: float) -> tuple[float, float]:
    """Validity guard of the second-order model: D(δ) and dD/dδ for δ = qᵀ(N − G)q.

    With foreshortening, δ is negative (G > N) and for deflections far beyond
    the second-order model's range (tip deflection ≳ 15 % of L on the light
    spec hub) J_T + δ − hᵀM_qq⁻¹h — the hub's effective inertia — would turn
    negative and the mass matrix indefinite (physics-notes §1, F5: the
    expansion is consistent only to second order). The Lagrangian is therefore
    written with D(δ) = δ for δ ≥ −a/2 and a smooth (C¹) saturation towards
    −a below, a = ``inertia_margin``; every nonlinear term is derived from the
    same D, so T + U stays exactly conserved. Inside the model's range
    (|δ| < a/2) nothing changes.
    """
    c = 0.5 * a
    if a <= 0.0 or delta >= -c:
        return delta, 1.0
    z = (-delta - c) / (a - c)
    th = np.tanh(z)
    return -c - (a - c) * th, 1.0 - th * th


def mass_matrix(q: np.ndarray, m: ArmModel) -> np.ndarray:
    """M(q) of (1.7)–(1.8): M_L with J_T + D(qᵀ(N − G)q) in the corner, (N+1, N+1)."""
    M = m.ML
    M[0, 0] += saturate_inertia(float(q @ m.NG @ q), inertia_margin(m))[0]
    return M


def derivatives(x: np.ndarray, tau: float, m: ArmModel, q_force: np.ndarray | None = None,
                theta_force: float = 0.0) -> np.ndarray:
    """ẋ of the nonlinear arm (1.7)–(1.8), x = [θ, q, θ̇, q̇] (2N+2,).

    ``theta_force`` and ``q_force`` add generalised forces (N m and N) on the
    right-hand side, for effects such as friction or gravity.
    """
    n = m.n_modes
    q, th_d, q_d = x[1:n + 1], x[n + 1], x[n + 2:]
    NG = m.NG
    _, slope = saturate_inertia(float(q @ NG @ q), inertia_margin(m))
    rhs = np.empty(n + 1)
    rhs[0] = tau + theta_force - 2.0 * slope * th_d * (q @ NG @ q_d)
    rhs[1:] = -(m.K - slope * th_d**2 * NG) @ q
    if q_force is not None:
        rhs[1:] += q_force
    acc = np.linalg.solve(mass_matrix(q, m), rhs)
    return np.concatenate([x[n + 1:], acc])


def energy(x: np.ndarray, m: ArmModel) -> float:
    """T + U of (1.6) with the foreshortening term, conserved when τ = 0 (J)."""
    n = m.n_modes
    q, th_d, q_d = x[1:n + 1], x[n + 1], x[n + 2:]
    d = saturate_inertia(float(q @ m.NG @ q), inertia_margin(m))[0]
    T = 0.5 * (m.J_T + d) * th_d**2 + th_d * (m.h @ q_d) + 0.5 * q_d @ m.Mqq @ q_d
    return float(T + 0.5 * q @ m.K @ q)


# --------------------------------------------------------------------------- linear
def linearize(m: ArmModel) -> tuple[np.ndarray, np.ndarray]:
    """Continuous state space (1.10): A_c (2N+2, 2N+2), B_c (2N+2, 1), about rest.

    Behind a voltage amplifier the back-EMF b = K_T·K_E/R damps the hub (``m.hub_damping``); the
    winding's lag L/R (about 1 ms) is left to the simulator (``plant.flexarm.kernel``), which keeps
    it as a state: the design model keeps its 2N+2 states.
    """
    n1 = m.n_modes + 1
    Minv = np.linalg.inv(m.ML)
    A = np.zeros((2 * n1, 2 * n1))
    A[:n1, n1:] = np.eye(n1)
    A[n1:, :n1] = -Minv @ m.KL
    if m.hub_damping > 0.0:
        A[n1:, n1:] = -Minv @ m.DL
    B = np.zeros((2 * n1, 1))
    B[n1:, 0] = Minv[:, 0]
    return A, B


def output_matrix(m: ArmModel) -> np.ndarray:
    """C of y = [θ, θ̇, ε₁..ε_k] = C x, shape (2 + k, 2N+2) (seed eq. 16, §4)."""
    n = m.n_modes
    k = m.C_eps.shape[0]
    C = np.zeros((2 + k, 2 * n + 2))
    C[0, 0] = 1.0
    C[1, n + 1] = 1.0
    C[2:, 1:n + 1] = m.C_eps
    return C


def state_space(m: ArmModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_c, B_c, C, D) of the linearised arm, outputs θ, θ̇, ε."""
    A, B = linearize(m)
    C = output_matrix(m)
    return A, B, C, np.zeros((C.shape[0], 1))


def discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (A_d, B_d) with sample time h (s), exact."""
    n, m_ = B.shape
    aug = np.zeros((n + m_, n + m_))
    aug[:n, :n], aug[:n, n:] = A, B
    E = expm(aug * h)
    return E[:n, :n], E[:n, n:]


def system_frequencies_hz(m: ArmModel) -> np.ndarray:
    """Flexible-mode frequencies of the linearised arm with the hub free, Hz.

    The eigenvalues of A_c (1.10) are 0, 0 (the rigid mode) and ±jΩ_k.
    """
    lam = np.linalg.eigvals(np.linalg.solve(m.ML, m.KL))
    lam = np.sort(lam.real[lam.real > 1e-9 * max(1.0, np.max(np.abs(lam.real)))])
    return np.sqrt(lam) / (2 * np.pi)


def locked_frequencies_hz(m: ArmModel) -> np.ndarray:
    """Flexible-mode frequencies of the model with the hub locked (θ ≡ 0), Hz: eigenvalues of (K, M_qq).

    Exact for the clamped-free mode set; a Ritz value (from above) for the pinned-free set.
    """
    lam = np.linalg.eigvals(np.linalg.solve(m.Mqq, m.K))
    return np.sqrt(np.maximum(np.sort(lam.real), 0.0)) / (2 * np.pi)
