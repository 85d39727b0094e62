"""Slow torque ramp in both directions: hub inertia and Coulomb + viscous friction by least squares.

A slow ramp moves the arm as one rigid body (the bending follows the
acceleration quasi-statically), so the hub obeys

    J_T θ̈ = τ − T_c sgn θ̇ − b θ̇ − τ₀,

J_T = I_h + ρAL³/3 + ML² + J_p the rigid inertia (physics-notes (1.5)), T_c
the Coulomb friction, b the viscous coefficient and τ₀ an offset of the
amplifier (both directions separate it from T_c). The equation is linear in
(J_T, T_c, b, τ₀) and is fitted by straight least squares (seed 001
appendix G) after smoothing *every* term with the same kernel F — a Gaussian
of width σ_F — so nothing is differentiated numerically:

    J_T (F''∗θ) + T_c sgn(F'∗θ) + b (F'∗θ) + τ₀ = F∗τ,

with F' and F'' the kernel's analytic derivatives applied to the encoder
angle (integration by parts: F∗θ̈ = F''∗θ). σ_F is chosen so the kernel
removes the first bending mode (attenuation e^{−(2πf₁σ_F)²/2} ≤ 4 %) whatever
the hub: the hub-free first frequency always lies above the hub-locked one,
and the rig file may be wrong, so f₁ is 0.8 × the model's hub-locked f₁.
Samples within the kernel's reach of a stop or a reversal are left out
(there the friction is static, not T_c sgn θ̇).

Confidence intervals: the smoothed residuals are correlated over the kernel
width, so the covariance is Newey–West (Bartlett weights, lag = kernel
width), not the textbook σ²(XᵀX)⁻¹ which would be several times too narrow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from analysis.identify.common import IdentifyError

PARAMS = ("J_T", "coulomb", "viscous", "offset")
UNITS = ("kg m^2", "N m", "N m s/rad", "N m")


@dataclass(frozen=True, eq=False)
class RampFit:
    """Least-squares hub parameters with 95 % intervals (Newey–West)."""

    values: np.ndarray      # (4,) J_T kg m², T_c N m, b N m s/rad, τ₀ N m
    ci95: np.ndarray        # (4,) half-widths
    n_used: int
    n_total: int
    kernel_s: float         # σ_F, s
    fit_percent: float      # of F∗τ by the fitted model
    velocity: np.ndarray    # (n_used,) rad/s, the samples used (for the friction plot)
    friction: np.ndarray    # (n_used,) N m, F∗τ − J_T F''∗θ: friction + offset as measured

    def get(self, name: str) -> tuple[float, float]:
        i = PARAMS.index(name)
        return float(self.values[i]), float(self.ci95[i])


def gaussian_kernels(sigma: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete F, F', F'' of a Gaussian of sd σ (s), truncated at ±4σ.

    The truncated, sampled derivatives are corrected to the exact moments
    (F∗1 = 1; F'∗t = 1, F'∗1 = 0; F''∗t² = 2, F''∗t = F''∗1 = 0): otherwise
    F''∗θ picks up a small multiple of θ itself, and θ grows by radians.
    """
    m = int(math.ceil(4 * sigma / h))
    tau = np.arange(-m, m + 1) * h
    g = np.exp(-0.5 * (tau / sigma) ** 2)
    F = g / g.sum()
    F1 = (-tau / sigma**2) * F
    F2 = ((tau / sigma**2) ** 2 - 1 / sigma**2) * F
    F1 = F1 * (-1.0 / float(tau @ F1))           # (x∗F')(t) = Σ x(t − τ)F'(τ): Σ τF' = −1
    F2 = F2 - F2.sum() * F
    F2 = F2 * (2.0 / float((tau**2) @ F2))
    return F, F1, F2


def _newey_west(X: np.ndarray, e: np.ndarray, lag: int) -> np.ndarray:
    """(XᵀX)⁻¹ S (XᵀX)⁻¹ with S = Σ_{|l|≤L} (1 − |l|/(L+1)) Σ_t u_t u_{t−l}ᵀ, u = X e."""
    n, p = X.shape
    U = X * e[:, None]
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    FU = np.fft.rfft(U, nfft, axis=0)
    # cross-correlations of every pair of columns at lags 0..L, by FFT
    R = np.fft.irfft(np.conj(FU)[:, :, None] * FU[:, None, :], nfft, axis=0)[: lag + 1]  # (L+1, p, p)
    w = 1.0 - np.arange(lag + 1) / (lag + 1)
    S = R[0] + np.einsum("l,lij->ij", w[1:], R[1:] + np.transpose(R[1:], (0, 2, 1)))
    Ainv = np.linalg.inv(X.T @ X)
    return Ainv @ S @ Ainv


def ramp_fit(t: np.ndarray, torque: np.ndarray, theta: np.ndarray, f1_hz: float | None = None) -> RampFit:
    """Fit J_T, T_c, b, τ₀ to a slow-ramp record.

    Parameters
    ----------
    t : (n,) s, uniform; torque : (n,) N m (commanded); theta : (n,) rad (encoder)
    f1_hz : the lowest frequency the arm can ring at, Hz; sets σ_F (e^{−(2πf₁σ_F)²/2} = 4 %)

    Raises
    ------
    IdentifyError
        If the hub did not move in both directions long enough to separate the terms.
    """
    h = float(np.median(np.diff(t)))
    sigma = max(0.03, 2.5 / (2 * math.pi * f1_hz)) if f1_hz else 0.25
    F, F1, F2 = gaussian_kernels(sigma, h)
    m = len(F) // 2
    n = len(t)
    if n < 4 * len(F):
        raise IdentifyError("record", f"{n * h:.3g} s", f"a ramp fit needs at least {4 * len(F) * h:.3g} s")
    th = theta - theta[0]
    v = np.convolve(th, F1, mode="same")
    a = np.convolve(th, F2, mode="same")
    tf = np.convolve(torque, F, mode="same")
    valid = np.zeros(n, bool)
    valid[m: n - m] = True
    # moving: faster than the quantisation noise of v and 2 % of the top speed
    q = float(np.min(np.diff(np.unique(np.round(theta, 12))))) if np.unique(theta).size > 1 else 0.0
    v_noise = q / math.sqrt(12.0) * math.sqrt(float(F1 @ F1))
    v_min = max(5.0 * v_noise, 0.02 * float(np.max(np.abs(v[valid]))) if valid.any() else 0.0)
    moving = valid & (np.abs(v) > v_min)
    # …and so for the whole kernel window, without a sign change: friction is T_c sgn θ̇ only there
    sgn = np.sign(v)
    ok = moving.copy()
    win = np.ones(2 * m + 1)
    for s_ in (1.0, -1.0):
        same = np.convolve((moving & (sgn == s_)).astype(float), win, mode="same") >= 2 * m + 1 - 0.5
        ok &= ~(sgn == s_) | same
    used = np.flatnonzero(ok)
    pos, neg = int(np.sum(sgn[used] > 0)), int(np.sum(sgn[used] < 0))
    need = 2 * m + 1  # one kernel window of sliding each way
    if pos < need or neg < need:
        raise IdentifyError("theta", f"{pos * h:.2g} s moving forwards, {neg * h:.2g} s backwards",
                            f"a ramp fit needs the hub sliding in both directions for at least {need * h:.2g} s each "
                            "(a slow torque ramp up and down, then the same negative)")
    X = np.column_stack([a[used], sgn[used], v[used], np.ones(used.size)])
    y = tf[used]
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ coef
    cov = _newey_west(X, e, 2 * m + 1)
    ci = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    fit = 100.0 * (1.0 - np.linalg.norm(e) / max(np.linalg.norm(y - y.mean()), 1e-300))
    return RampFit(coef, ci, int(used.size), n, sigma, float(fit), v[used], y - coef[0] * a[used])
