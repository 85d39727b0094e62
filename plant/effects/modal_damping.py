"""Structural damping 2ζωᵢ on every bending mode.

The damping matrix is modal in the beam's own (hub-locked) modes: with the
generalised eigenvectors V of (K, M_qq), VᵀM_qqV = I and VᵀKV = diag(ωᵢ²),
D = M_qq V diag(2ζωᵢ) Vᵀ M_qq. For exact clamped-free eigenfunctions this is
diag(2ζωᵢmᵢᵢ). Linear: integrated exactly by the kernel.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.linalg import eigh

from plant.effects.base import EffectDef, ParamDef


def modal_damping_matrix(Mqq: np.ndarray, K: np.ndarray, ratio: float) -> np.ndarray:
    """D (N, N), N s/m, giving damping ratio ``ratio`` on every mode of (K, M_qq)."""
    lam, V = eigh(K, Mqq)  # V is M_qq-normalised
    MV = Mqq @ V
    return MV @ np.diag(2.0 * ratio * np.sqrt(np.maximum(lam, 0.0))) @ MV.T


EFFECT = EffectDef(
    id="modal_damping",
    kinds=("flexible_arm",),
    params=(ParamDef("ratio", "–", lambda rig: (0.0, 0.3)),),
    apply=lambda truth, p, rig: replace(truth, damping_ratio=p["ratio"]),
    physics="structural damping 2ζωᵢ on every bending mode",
)
