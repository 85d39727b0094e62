"""Discrete LQR for the flexible arm: weights, steady-state and finite-horizon gains.

Model x(k+1) = A x(k) + B u(k) (``controllers.armmodel``), cost

    J = ½ xᵀ(H) S x(H) + ½ Σ_{k=0}^{H−1} (xᵀQx + uᵀRu)

(seed 001 appendix D; the seed sums from k = 1, physics-notes.md §6 G1 —
harmless). The control law is u = −K (x̂ − x_ref).

- Steady state: K = (BᵀPB + R)⁻¹BᵀPA with P the DARE solution,
  ``control.dlqr`` (physics-notes.md §7).
- Finite horizon, the seed's backward recursion, S(H) = S:
  K(k) = (BᵀS(k+1)B + R)⁻¹BᵀS(k+1)A,
  S(k) = Aᵀ[S(k+1) − S(k+1)B(BᵀS(k+1)B + R)⁻¹BᵀS(k+1)]A + Q,
  which converges to ``dlqr``'s K going backwards from the horizon.

Weight presets (state x = [θ, q, θ̇, q̇]):

- ``"seed"`` — appendix F / ``data/thesis/lqr_*.csv``: Q = diag(6e5 on θ, q,
  θ̇; 1 on q̇), R = 2, S = diag(800 on θ, q, θ̇; 1e4 on q̇). In the thesis's
  units for a different arm; on the default rig it gives a sluggish loop
  (θ pole at −1 s⁻¹) that leaves the first mode almost undamped (ζ ≈ 0.02):
  see docs/controllers.md.
- ``"armlab"`` (default) — Bryson-style weights on what matters physically:
  the tip's position error L(θ − θ_ref) + u(L), with u(L) = φ(L)·q, and
  the elastic kinetic energy ½q̇ᵀM_qq q̇ (vibration), against the torque:
  Q = w_tip cᵀc + w_vib diag(0, 0, M_qq) + ε I, R = 1, S = Q.
"""

from __future__ import annotations

import numpy as np

from controllers.armmodel import ArmDesignModel
from controllers.base import GainError

PRESETS = ("armlab", "seed")

# Seed 001 appendix F (data/thesis/lqr_Q_state_weight.csv, lqr_R_input_weight.csv,
# lqr_S_terminal_weight.csv); the pattern is extended to N ≠ 2 modes.
SEED_Q = (6e5, 1.0)      # (θ, q, θ̇), q̇
SEED_R = 2.0
SEED_S = (800.0, 1e4)    # (θ, q, θ̇), q̇

# armlab preset (Bryson's rule): 1 N m of torque costs as much as 18 mm of
# tip error (1/√3000) or 0.05 J of elastic kinetic energy (10·q̇ᵀM_qq q̇ = 1).
# Chosen on the default rig for a 1 rad quintic move in 1 s: dominant poles
# −11 ± 12j s⁻¹ against ≈ −4 for a PD of the same rise time, 1.1 N m peak.
ARMLAB_TIP = 3000.0      # 1/m²
ARMLAB_VIB = 10.0        # 1/(kg m²/s²)
ARMLAB_R = 1.0           # 1/(N m)²
# Keeps Q ≻ 0 so every state is seen; far below the other weights.
ARMLAB_EPS = 1e-3


def seed_weights(n_modes: int) -> dict[str, np.ndarray]:
    """The thesis's Q (n, n), R (1, 1) and S (n, n) for N modes (seed appendix F)."""
    N = n_modes
    pos, vel = SEED_Q
    Q = np.diag([pos] * (N + 2) + [vel] * N)
    S = np.diag([SEED_S[0]] * (N + 2) + [SEED_S[1]] * N)
    return {"Q": Q, "R": np.array([[SEED_R]]), "S": S}


def armlab_weights(dm: ArmDesignModel) -> dict[str, np.ndarray]:
    """The default weights Q, R, S of the module docstring for this rig."""
    n, N = dm.n, dm.n_modes
    c = np.zeros(n)
    c[0] = dm.length
    c[1:N + 1] = dm.tip[1:N + 1]
    Q = ARMLAB_TIP * np.outer(c, c) + ARMLAB_EPS * np.eye(n)
    Q[N + 2:, N + 2:] += ARMLAB_VIB * dm.Mqq
    Q = 0.5 * (Q + Q.T)
    return {"Q": Q, "R": np.array([[ARMLAB_R]]), "S": Q.copy()}


def preset_weights(dm: ArmDesignModel, preset: str) -> dict[str, np.ndarray]:
    if preset == "armlab":
        return armlab_weights(dm)
    if preset == "seed":
        return seed_weights(dm.n_modes)
    raise GainError("weights.preset", preset, f"unknown preset; expected one of {', '.join(PRESETS)}")


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state discrete LQR: K (m, n) and the DARE solution P (n, n), via ``control.dlqr``."""
    import control

    try:
        K, P, _ = control.dlqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types for an unsolvable DARE
        raise GainError("weights.Q", None, f"the Riccati equation has no stabilising solution ({exc}); "
                                           "Q must make the rigid mode (θ) and every flexible mode visible") from None
    rho = float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
    if rho >= 1.0:  # a mode Q does not see is left as it is: the rigid mode or an undamped one
        raise GainError("weights.Q", None, f"the Riccati equation has no stabilising solution (largest "
                                           f"closed-loop |eigenvalue| {rho:.6g}); Q must make the rigid mode (θ) "
                                           "and every flexible mode visible")
    return np.asarray(K), np.asarray(P)


def finite_horizon_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, S: np.ndarray,
                         steps: int) -> np.ndarray:
    """Time-varying gains K(0..H−1) of the finite-horizon LQR, seed appendix D.

    Backward Riccati recursion from S(H) = S (module docstring).

    Returns
    -------
    ndarray, shape (H, m, n)
        K[k] is the gain applied k samples after the start of the horizon;
        K[H − 1] is the last one, computed from S itself.
    """
    n, m = B.shape
    Ks = np.empty((steps, m, n))
    Sk = np.array(S, dtype=float)
    for k in range(steps - 1, -1, -1):
        BtS = B.T @ Sk
        Ks[k] = np.linalg.solve(BtS @ B + R, BtS @ A)
        # S(k) = Aᵀ S(k+1) (A − B K(k)) + Q, the same as the seed's bracket form
        Sk = A.T @ Sk @ (A - B @ Ks[k]) + Q
        Sk = 0.5 * (Sk + Sk.T)  # keep the iterate symmetric against rounding
    return Ks


def closed_loop_eigs(A: np.ndarray, B: np.ndarray, K: np.ndarray, C: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Eigenvalues (2n,) of plant + filter-form estimator + u = −K x̂(k|k).

    States [x, x̂(k|k−1)]; with z = C x,
    x⁺ = (A − BKMC) x − BK(I − MC) x̂,  x̂⁺ = (A − BK)MC x + (A − BK)(I − MC) x̂.
    By separation this is eig(A − BK) ∪ eig(A − LC) with L = AM; computing it
    whole also catches gains that are not a consistent pair.
    """
    n = A.shape[0]
    MC = M @ C
    I_MC = np.eye(n) - MC
    ABK = A - B @ K
    top = np.hstack([A - B @ K @ MC, -B @ K @ I_MC])
    bottom = np.hstack([ABK @ MC, ABK @ I_MC])
    return np.linalg.eigvals(np.vstack([top, bottom]))


def continuous_poles(eigs: np.ndarray, h: float) -> np.ndarray:
    """s = ln(λ)/h, rad/s: the discrete eigenvalues as continuous-time poles."""
    z = np.asarray(eigs, dtype=complex)
    with np.errstate(divide="ignore"):
        return np.log(z) / h
