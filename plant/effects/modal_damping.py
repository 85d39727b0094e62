"""Structural damping 2ζωᵢ on every bending mode of the released arm.

ζ is the damping ratio each mode shows when the hub turns freely (zero torque from a current amplifier):
what a ring-down of the released arm measures (physics-notes §2 on the hub-free modes). The matrix is
classical in the released modes: with the generalised eigenvectors V of (K_L, M_L) on z = [θ, q],
VᵀM_LV = I and VᵀK_LV = diag(ωᵢ²), D = M_L V diag(2ζωᵢ) Vᵀ M_L, with no damping on the rigid rotation
(ω₀ = 0). That rotation is z = e_θ (K_L e_θ = 0), so D e_θ = 0: D acts on the bending coordinates only,
as internal damping must. A hub braked still (simulated as a hub too heavy to turn) has the clamped-free
modes as its released ones, so its ζ is the same ratio there.

Before this definition ζ referred to the hub-locked modes, and a measured ζ of 0.5 % typed in became
1.7–2.3 % on the released arm. The rig's ``arm.damping_law`` picks how ζ spreads over the modes:
"modal" (the same ζ on every mode, the default) or "kelvin-voigt" (a viscoelastic material: ζ on the
first mode, ∝ ω above it; ζ₂/ζ₁ = ω₂/ω₁ = 2.67 on the default arm). Linear: integrated exactly by the
kernel.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.linalg import eigh

from plant.effects.base import EffectDef, ParamDef


DAMPING_LAWS = ("modal", "kelvin-voigt")   # arm.damping_law: how ζ spreads over the modes


def classical_damping_matrix(M: np.ndarray, K: np.ndarray, ratio: float, rigid_modes: int = 0,
                             law: str = "modal") -> np.ndarray:
    """Classical damping of (K, M), none on the first ``rigid_modes`` (ω = 0) modes.

    ``law = "modal"``: ζᵢ = ``ratio`` on every mode, D = M V diag(2ζωᵢ) Vᵀ M. ``"kelvin-voigt"``: the
    beam's material is viscoelastic (σ = E(ε + β ε̇)), so D = β K, stiffness-proportional, and
    ζᵢ = β ωᵢ / 2 grows with frequency; β = 2·ratio/ω₁ makes ``ratio`` the first elastic mode's ζ.
    Units those of M·ω (N s/m on modal coordinates, N m s/rad on θ).
    """
    if law not in DAMPING_LAWS:
        raise ValueError(f"damping law {law!r}: expected one of {DAMPING_LAWS}")
    lam, V = eigh(K, M)  # V is M-normalised, lam ascending
    w = np.sqrt(np.maximum(lam, 0.0))
    if law == "kelvin-voigt":
        return (2.0 * ratio / w[rigid_modes]) * 0.5 * (K + K.T)
    w[:rigid_modes] = 0.0
    MV = M @ V
    D = MV @ np.diag(2.0 * ratio * w) @ MV.T
    return 0.5 * (D + D.T)


def modal_damping_matrix(ML: np.ndarray, KL: np.ndarray, ratio: float, law: str = "modal") -> np.ndarray:
    """D (N+1, N+1), on z = [θ, q] (N m s/rad, N s/m): damping ratio ``ratio`` on every released mode
    (``law = "kelvin-voigt"``: on the first, growing as ωᵢ/ω₁ above it).

    ``ML``, ``KL``: the linearised mass and stiffness of the arm with its hub (1.9), the hub's inertia
    including the motor rotor. Row and column 0 (θ) are zero.
    """
    D = classical_damping_matrix(ML, KL, ratio, rigid_modes=1, law=law)
    D[0, :] = D[:, 0] = 0.0     # exactly so in theory (D e_θ = 0); this clears rounding
    return D


EFFECT = EffectDef(
    id="modal_damping",
    kinds=("flexible_arm",),
    params=(ParamDef("ratio", "–", lambda rig: (0.0, 0.3), doc="ζ of each mode with the hub released"),),
    apply=lambda truth, p, rig: replace(truth, damping_ratio=p["ratio"]),
    physics="structural damping 2ζωᵢ on every bending mode of the released arm (ζ as a free ring-down measures it)",
)
