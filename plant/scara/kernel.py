"""Fixed-step simulation kernel of the SCARA "Chula 2" (numba).

Used by the simulated driver and the offline simulator. State and input:

- x = [θ₁, θ₂, d₃, θ̇₁, θ̇₂, ḋ₃], shape (6,), rad, rad, m, rad/s, rad/s, m/s;
- u = [τ₁, τ₂, f₃], shape (3,), N m, N m, N, held over each sample (ZOH).

Each sample of length h is split into ``nsub`` substeps h_s = h/nsub. A
substep is one RK4 step of the smooth dynamics

    D(q) q̈ = u − h(q, q̇) − g(q) − b ∘ q̇ + f_stop(q, q̇)

(physics-notes.md §5 (5.3), corrected per §6 S4–S7), followed by a Coulomb
friction impulse (Moreau time-stepping, see :func:`step`).

End stops: beyond a joint limit a spring–damper pushes back, with force
max(0, kδ + cδ̇) for penetration δ ≥ 0 (it never pulls, so it only
dissipates). k and c follow from a stop frequency ω_stop and damping ratio
ζ_stop on the smallest effective inertia of the joint, and
:func:`default_substeps` picks nsub so that |λ|·h_s ≤ 0.3 for the stiffest
linearised mode (stops engaged, viscous friction included).

Parameter vector (float64, length ``N_PARAMS`` = 23), built by
:func:`pack_params`:

=======  =====================  =========================================
index    name                   unit
=======  =====================  =========================================
0, 1, 2  A, B, C of (5.3)       kg m²
3        m₃ (quill + payload)   kg
4        g                      m/s²
5–7      viscous b₁, b₂, b₃     N m s/rad, N m s/rad, N s/m
8–10     Coulomb T₁, T₂, T₃     N m, N m, N
11–13    lower limits θ₁, θ₂, d₃  rad, rad, m (d₃: 0)
14–16    upper limits θ₁, θ₂, d₃  rad, rad, m (d₃: stroke)
17–19    stop stiffness k₁…k₃   N m/rad, N m/rad, N/m
20–22    stop damping c₁…c₃     N m s/rad, N m s/rad, N s/m
=======  =====================  =========================================
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from plant.errors import InputError
from plant.rig import ScaraRig
from plant.scara.dynamics import mass_matrix, scara_params

__all__ = ["N_PARAMS", "STOP_OMEGA", "STOP_ZETA", "pack_params", "step", "simulate", "default_substeps"]

P_A, P_B, P_C, P_M3, P_G = 0, 1, 2, 3, 4
P_VISC, P_COUL, P_LO, P_HI, P_K, P_CD = 5, 8, 11, 14, 17, 20
N_PARAMS = 23

# A stop at 3000 rad/s (≈ 480 Hz) stops a quill dropped from the top of the
# spec stroke (3.1 m/s) within about 0.5 mm.
STOP_OMEGA = 3000.0
STOP_ZETA = 0.7
# RK4 is stable to |λh| ≈ 2.8; 0.3 keeps the stop transients accurate too.
_OMEGA_H_MAX = 0.3


def _triple(name: str, v: ArrayLike) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError(f"{name} = {v!r}: must be three finite numbers >= 0 (joints 1, 2, 3)")
    return a


def _theta2_grid(rig: ScaraRig) -> NDArray[np.float64]:
    lo, hi = rig.limits.theta2
    return np.linspace(lo, hi, 91)


def pack_params(rig: ScaraRig, payload: float = 0.0, viscous: ArrayLike = (0.0, 0.0, 0.0),
                coulomb: ArrayLike = (0.0, 0.0, 0.0), *, stop_omega: float = STOP_OMEGA,
                stop_zeta: float = STOP_ZETA) -> NDArray[np.float64]:
    """The kernel's flat parameter vector (layout in the module docstring).

    Parameters
    ----------
    rig : ScaraRig
    payload : float
        kg on the quill; adds to m₃ in A, B, C and f₃ (see :func:`scara_params`).
    viscous : array_like, shape (3,)
        b₁, b₂ (N m s/rad), b₃ (N s/m).
    coulomb : array_like, shape (3,)
        Friction levels T₁, T₂ (N m), T₃ (N); static = kinetic.
    stop_omega, stop_zeta : float
        End-stop natural frequency (rad/s) and damping ratio on each joint's
        smallest effective inertia 1/max W_jj (W = D⁻¹ over the θ₂ range).

    Returns
    -------
    ndarray, shape (N_PARAMS,)
    """
    visc, coul = _triple("viscous", viscous), _triple("coulomb", coulomb)
    if not (math.isfinite(stop_omega) and stop_omega > 0 and math.isfinite(stop_zeta) and stop_zeta >= 0):
        raise InputError(f"stop_omega = {stop_omega!r}, stop_zeta = {stop_zeta!r}: must be > 0 and >= 0")
    sp = scara_params(rig, payload)
    w_max = np.zeros(3)
    for t2 in _theta2_grid(rig):
        w_max = np.maximum(w_max, np.diag(np.linalg.inv(mass_matrix((0.0, t2, 0.0), sp))))
    m_eff = 1.0 / w_max
    lim = rig.limits
    out = np.empty(N_PARAMS)
    out[P_A:P_G + 1] = sp.A, sp.B, sp.C, sp.m3, sp.gravity
    out[P_VISC:P_VISC + 3] = visc
    out[P_COUL:P_COUL + 3] = coul
    out[P_LO:P_LO + 3] = lim.theta1[0], lim.theta2[0], 0.0
    out[P_HI:P_HI + 3] = lim.theta1[1], lim.theta2[1], rig.link3.stroke
    out[P_K:P_K + 3] = stop_omega**2 * m_eff
    out[P_CD:P_CD + 3] = 2.0 * stop_zeta * stop_omega * m_eff
    return out


def default_substeps(rig: ScaraRig, h: float, params: NDArray[np.float64] | None = None) -> int:
    """Number of RK4 substeps per sample h (s) so that |λ|·h/nsub ≤ 0.3.

    λ runs over the eigenvalues of the linearised smooth dynamics with every
    end stop engaged, ẍ = −W(K x + (C_stop + b) ẋ), on a grid of θ₂ over its
    limits; ``params`` defaults to ``pack_params(rig)`` (pass your own when
    the viscous coefficients are large).
    """
    if not (math.isfinite(h) and h > 0):
        raise InputError(f"h = {h!r}: must be a sample time > 0 s")
    p = pack_params(rig) if params is None else np.asarray(params, dtype=float)
    K = np.diag(p[P_K:P_K + 3])
    Cd = np.diag(p[P_CD:P_CD + 3] + p[P_VISC:P_VISC + 3])
    lam = 0.0
    for t2 in _theta2_grid(rig):
        c2 = math.cos(t2)
        d12 = p[P_C] + p[P_B] * c2
        D = np.array([[p[P_A] + p[P_C] + 2 * p[P_B] * c2, d12, 0.0], [d12, p[P_C], 0.0], [0.0, 0.0, p[P_M3]]])
        W = np.linalg.inv(D)
        M = np.block([[np.zeros((3, 3)), np.eye(3)], [-W @ K, -W @ Cd]])
        lam = max(lam, float(np.max(np.abs(np.linalg.eigvals(M)))))
    return max(1, math.ceil(lam * h / _OMEGA_H_MAX))


@njit(cache=True, inline="always")
def _stop(q, v, lo, hi, k, c):
    """End-stop force on one joint (N m or N): zero inside [lo, hi], never pulling."""
    if q < lo:
        f = k * (lo - q) - c * v
        return f if f > 0.0 else 0.0
    if q > hi:
        f = k * (q - hi) + c * v
        return -f if f > 0.0 else 0.0
    return 0.0


@njit(cache=True, inline="always")
def _accel(p, q1, q2, q3, v1, v2, v3, u1, u2, u3):
    """q̈ of the smooth part: D⁻¹(u − h − g − b∘q̇ + f_stop), (5.3)."""
    A, B, C, m3 = p[P_A], p[P_B], p[P_C], p[P_M3]
    c2, s2 = math.cos(q2), math.sin(q2)
    t1 = (u1 - p[P_VISC] * v1 + _stop(q1, v1, p[P_LO], p[P_HI], p[P_K], p[P_CD])
          + B * s2 * (2.0 * v1 * v2 + v2 * v2))
    t2 = (u2 - p[P_VISC + 1] * v2 + _stop(q2, v2, p[P_LO + 1], p[P_HI + 1], p[P_K + 1], p[P_CD + 1])
          - B * s2 * v1 * v1)
    t3 = (u3 - p[P_VISC + 2] * v3 + _stop(q3, v3, p[P_LO + 2], p[P_HI + 2], p[P_K + 2], p[P_CD + 2])
          - m3 * p[P_G])
    d11, d12 = A + C + 2.0 * B * c2, C + B * c2
    det = d11 * C - d12 * d12
    return (C * t1 - d12 * t2) / det, (d11 * t2 - d12 * t1) / det, t3 / m3


@njit(cache=True, inline="always")
def _objective(w11, w12, w22, v1, v2, P1, P2):
    """½PᵀWP + Pᵀv: post-impulse kinetic energy up to a constant (Moreau's maximal dissipation)."""
    return 0.5 * (w11 * P1 * P1 + 2.0 * w12 * P1 * P2 + w22 * P2 * P2) + P1 * v1 + P2 * v2


@njit(cache=True)
def _friction12(w11, w12, w22, v1, v2, L1, L2):
    """Coulomb impulses (P₁, P₂, stick₁, stick₂) on the coupled joints 1–2.

    Exact minimiser of the post-impulse kinetic energy over |P_j| ≤ L_j, by
    enumerating the 9 stick/slide(±) combinations. With one frictional joint
    it is the single-joint rule P = clip(−v_j/W_jj, ±L_j).
    """
    best, bP1, bP2, bs1, bs2 = np.inf, 0.0, 0.0, False, False
    for m1 in range(-1, 2):
        if m1 == 0 and L1 <= 0.0:
            continue
        for m2 in range(-1, 2):
            if m2 == 0 and L2 <= 0.0:
                continue
            if m1 == 0 and m2 == 0:
                det = w11 * w22 - w12 * w12
                P1 = -(w22 * v1 - w12 * v2) / det
                P2 = -(w11 * v2 - w12 * v1) / det
            elif m1 == 0:
                P2 = m2 * L2
                P1 = -(v1 + w12 * P2) / w11
            elif m2 == 0:
                P1 = m1 * L1
                P2 = -(v2 + w12 * P1) / w22
            else:
                P1, P2 = m1 * L1, m2 * L2
            if abs(P1) > L1 or abs(P2) > L2:
                continue
            f = _objective(w11, w12, w22, v1, v2, P1, P2)
            if f < best:
                best, bP1, bP2, bs1, bs2 = f, P1, P2, m1 == 0, m2 == 0
    return bP1, bP2, bs1, bs2


@njit(cache=True)
def step(params, x, u, h, nsub, out):
    """Advance the state by one sample h with u held constant; write into ``out``.

    Each of the ``nsub`` substeps h_s = h/nsub is one RK4 step of the smooth
    dynamics followed by a Coulomb impulse (Moreau): with W = D(q)⁻¹ the
    impulse that would stop joint j is P_stop = −q̇_j/W_jj; if |P_stop| ≤
    T_j h_s the joint sticks (its velocity set to exactly 0), else it slides
    with P = −sign(q̇_j) T_j h_s. Impulses act through W (Δq̇ = W P) and
    positions are corrected by ½h_s Δq̇. Joints 1 and 2 are coupled through
    W, so their pair of impulses is solved jointly (the exact box-constrained
    minimum of the post-impulse kinetic energy, :func:`_friction12`) rather
    than one after the other, which would let a stuck joint creep at O(h_s).
    Joint 3 is decoupled (W₁₃ = W₂₃ = 0).

    Parameters
    ----------
    params : ndarray, shape (N_PARAMS,)
        From :func:`pack_params`.
    x : ndarray, shape (6,)
        State at the start of the sample; may be the same array as ``out``.
    u : ndarray, shape (3,)
        [τ₁, τ₂, f₃], N m, N m, N.
    h : float
        Sample time, s.
    nsub : int
        Substeps per sample (see :func:`default_substeps`).
    out : ndarray, shape (6,)
        Receives the state at the end of the sample.
    """
    p = params
    hs = h / nsub
    q1, q2, q3, v1, v2, v3 = x[0], x[1], x[2], x[3], x[4], x[5]
    u1, u2, u3 = u[0], u[1], u[2]
    L1, L2, L3 = p[P_COUL] * hs, p[P_COUL + 1] * hs, p[P_COUL + 2] * hs
    for _ in range(nsub):
        a1, a2, a3 = _accel(p, q1, q2, q3, v1, v2, v3, u1, u2, u3)
        b1, b2, b3 = _accel(p, q1 + 0.5 * hs * v1, q2 + 0.5 * hs * v2, q3 + 0.5 * hs * v3,
                            v1 + 0.5 * hs * a1, v2 + 0.5 * hs * a2, v3 + 0.5 * hs * a3, u1, u2, u3)
        c1, c2, c3 = _accel(p, q1 + 0.5 * hs * (v1 + 0.5 * hs * a1), q2 + 0.5 * hs * (v2 + 0.5 * hs * a2),
                            q3 + 0.5 * hs * (v3 + 0.5 * hs * a3),
                            v1 + 0.5 * hs * b1, v2 + 0.5 * hs * b2, v3 + 0.5 * hs * b3, u1, u2, u3)
        d1, d2, d3 = _accel(p, q1 + hs * (v1 + 0.5 * hs * b1), q2 + hs * (v2 + 0.5 * hs * b2),
                            q3 + hs * (v3 + 0.5 * hs * b3),
                            v1 + hs * c1, v2 + hs * c2, v3 + hs * c3, u1, u2, u3)
        # RK4 on (q, q̇): the stage velocities are v + (h/2)a etc., folded in.
        q1 += hs * v1 + hs * hs / 6.0 * (a1 + b1 + c1)
        q2 += hs * v2 + hs * hs / 6.0 * (a2 + b2 + c2)
        q3 += hs * v3 + hs * hs / 6.0 * (a3 + b3 + c3)
        v1 += hs / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        v2 += hs / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        v3 += hs / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)

        if L1 > 0.0 or L2 > 0.0:
            cc = math.cos(q2)
            d11, d12, d22 = p[P_A] + p[P_C] + 2.0 * p[P_B] * cc, p[P_C] + p[P_B] * cc, p[P_C]
            det = d11 * d22 - d12 * d12
            w11, w12, w22 = d22 / det, -d12 / det, d11 / det
            P1, P2, s1, s2 = _friction12(w11, w12, w22, v1, v2, L1, L2)
            dv1 = w11 * P1 + w12 * P2
            dv2 = w12 * P1 + w22 * P2
            if s1:
                dv1 = -v1  # exact zero for a stuck joint, not v + W P rounding
            if s2:
                dv2 = -v2
            v1 += dv1
            v2 += dv2
            q1 += 0.5 * hs * dv1
            q2 += 0.5 * hs * dv2
        if L3 > 0.0:
            dv3 = -v3 if abs(v3) * p[P_M3] <= L3 else -math.copysign(L3, v3) / p[P_M3]
            v3 += dv3
            q3 += 0.5 * hs * dv3
    out[0], out[1], out[2], out[3], out[4], out[5] = q1, q2, q3, v1, v2, v3


@njit(cache=True, nogil=True)   # whole records: the GIL stays free for the web process's other threads
def simulate(params, x0, U, h, nsub):
    """Run :func:`step` over an input sequence.

    Parameters
    ----------
    params : ndarray, shape (N_PARAMS,)
    x0 : ndarray, shape (6,)
        Initial state.
    U : ndarray, shape (n, 3)
        Inputs, one row per sample (ZOH).
    h : float
        Sample time, s.
    nsub : int
        Substeps per sample.

    Returns
    -------
    ndarray, shape (n + 1, 6)
        X[0] = x0, X[k + 1] the state after input U[k].
    """
    n = U.shape[0]
    X = np.empty((n + 1, 6))
    X[0, :] = x0
    for k in range(n):
        step(params, X[k], U[k], h, nsub, X[k + 1])
    return X
