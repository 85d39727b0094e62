"""A torsional spring between the motor rotor and the beam clamp.

The hub splits into a rotor (inertia J_m: ``Motor.rotor_inertia_or_default``)
and a clamp (I_h − J_m) joined by k; the motor torque and the hub friction act
on the rotor, and θ, θ̇ are measured on the motor side (encoder and tach sit
on the motor). Linear: integrated exactly by the kernel.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from plant.effects.base import EffectDef, ParamDef


def add_spring(K: np.ndarray, i: int, j: int, stiffness: float) -> None:
    """Add a spring of ``stiffness`` (N m/rad) between coordinates i and j to K (in place)."""
    K[i, i] += stiffness
    K[j, j] += stiffness
    K[i, j] -= stiffness
    K[j, i] -= stiffness


EFFECT = EffectDef(
    id="hub_compliance",
    kinds=("flexible_arm",),
    params=(ParamDef("stiffness", "N m/rad", lambda rig: (0.5, 1e5)),),
    apply=lambda truth, p, rig: replace(truth, compliance=p["stiffness"]),
    physics="torsional spring between the motor rotor and the beam clamp; θ measured on the motor side",
)
