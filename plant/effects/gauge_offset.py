"""A constant bias on each strain channel (bridge imbalance, thermal drift)."""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="gauge_offset",
    kinds=("flexible_arm",),
    params=(ParamDef("offsets", "–", lambda rig: (-2e-3, 2e-3), size=lambda rig: len(rig.gauges.positions)),),
    apply=lambda truth, p, rig: replace(truth, gauge_offsets=tuple(p["offsets"])),
    physics="constant bias on each strain channel",
)
