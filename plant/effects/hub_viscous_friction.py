"""Viscous friction at the hub: −b·θ̇ (motor side of the drive).

Linear, so the kernel puts it in the exactly-integrated linear part: the
entry b on the friction joint's diagonal of the damping matrix.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from plant.effects.base import EffectDef, ParamDef


def add_viscous(D: np.ndarray, joint: int, coefficient: float) -> None:
    """Add −b·v at ``joint`` to the generalised damping matrix D (in place), N m s/rad."""
    D[joint, joint] += coefficient


EFFECT = EffectDef(
    id="hub_viscous_friction",
    kinds=("flexible_arm",),
    params=(ParamDef("coefficient", "N m s/rad", lambda rig: (0.0, 2.0)),),
    apply=lambda truth, p, rig: replace(truth, viscous=p["coefficient"]),
    physics="−b·θ̇ at the hub",
)
