"""Strain gauges: ε = C_ε q, recovery of q, and the deflection along the beam.

Seed 000 eq. (17), corrected (physics-notes §4 and §6 F11): with N modes and
k ≥ N gauges, q̂ = C_ε⁺ε = (C_εᵀWC_ε)⁻¹C_εᵀWε, W = diag(1/σ²) for unequal
noise; the part of ε that no combination of the N modes explains,
r = (I − C_εC_ε⁺)ε, is what an unmodelled higher mode leaves behind.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant.flexarm.model import ArmModel


@dataclass(frozen=True, eq=False)
class StrainInverse:
    """Least-squares map from strains (k,) to modal coordinates (N,).

    Attributes
    ----------
    pinv : (N, k) C_ε⁺, m
    cond : condition number of C_ε (2-norm)
    cond_scaled : condition number with unit-norm columns (the conditioning of
        the mode *shapes* at the gauges, independent of the modes' scale)
    residual : (k, k) I − C_ε C_ε⁺, projector onto what the N modes cannot explain
    cov_unit : (N, N) cov(q̂)/σ² for white gauge noise σ, m²
    """

    pinv: np.ndarray
    cond: float
    cond_scaled: float
    residual: np.ndarray
    cov_unit: np.ndarray


def strain_inverse(C_eps: np.ndarray, sigma: np.ndarray | None = None) -> StrainInverse:
    """Build the least-squares inverse of C_ε (k, N); ``sigma`` (k,) weights the gauges."""
    C = np.asarray(C_eps, dtype=float)
    k, n = C.shape
    if k < n:
        raise ValueError(f"{k} gauges cannot resolve {n} modes: need at least as many gauges as modes")
    w = np.ones(k) if sigma is None else 1.0 / np.asarray(sigma, dtype=float) ** 2
    CtW = C.T * w
    normal = CtW @ C
    pinv = np.linalg.solve(normal, CtW)
    s = np.linalg.svd(C, compute_uv=False)
    s_scaled = np.linalg.svd(C / np.linalg.norm(C, axis=0), compute_uv=False)
    return StrainInverse(
        pinv=pinv, cond=float(s[0] / s[-1]), cond_scaled=float(s_scaled[0] / s_scaled[-1]),
        residual=np.eye(k) - C @ pinv, cov_unit=np.linalg.inv(C.T @ C),
    )


def q_from_strain(eps: np.ndarray, inv: StrainInverse) -> np.ndarray:
    """q̂ (…, N) from strains ε (…, k)."""
    return np.asarray(eps) @ inv.pinv.T


def deflection(m: ArmModel, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """u(x, t) = Σ φᵢ(x) qᵢ(t) (1.1), m. x (p,) in m; q (N,) or (n, N) → (p,) or (n, p)."""
    phi = m.modes.shape(np.asarray(x, dtype=float))  # (N, p)
    return np.asarray(q) @ phi


def tip_from_strain_gain(m: ArmModel, inv: StrainInverse) -> np.ndarray:
    """g (k,) with u(L) ≈ gᵀε, m (physics-notes §4)."""
    return m.modes.shape(m.length)[:, 0] @ inv.pinv
