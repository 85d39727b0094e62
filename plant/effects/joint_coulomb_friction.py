"""SCARA: Coulomb friction with stiction at each joint (N m, N m, N).

Same time-stepping law as the arm's hub (``hub_coulomb_friction.friction_impulse``).
"""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="joint_coulomb_friction",
    kinds=("scara",),
    params=(ParamDef("torques", "N m (joint 3: N)",
                     lambda rig: (0.0, 0.5 * min(rig.limits.tau1, rig.limits.tau2, rig.limits.f3)),
                     size=lambda rig: 3),),
    apply=lambda truth, p, rig: replace(truth, coulomb=tuple(p["torques"])),
    physics="−Tᵢ·sign(q̇ᵢ) at each joint, with stiction",
)
