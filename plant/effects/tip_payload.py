"""An unknown extra point mass at the tip.

Changes the tip boundary condition, so the mode shapes, the frequencies and
every modal constant are recomputed (``plant.flexarm.model.arm_model`` with
``extra_tip_mass``).
"""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="tip_payload",
    kinds=("flexible_arm",),
    params=(ParamDef("mass", "kg", lambda rig: (0.0, max(1.0, 3.0 * rig.arm.mass))),),
    apply=lambda truth, p, rig: replace(truth, payload=p["mass"]),
    physics="unknown extra mass at the tip",
)
