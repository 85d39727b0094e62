"""SCARA: viscous friction −bᵢ q̇ᵢ at each joint (N m s/rad, N m s/rad, N s/m)."""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="joint_viscous_friction",
    kinds=("scara",),
    params=(ParamDef("coefficients", "N m s/rad (joint 3: N s/m)", lambda rig: (0.0, 200.0), size=lambda rig: 3),),
    apply=lambda truth, p, rig: replace(truth, viscous=tuple(p["coefficients"])),
    physics="−bᵢ·q̇ᵢ at each joint",
)
