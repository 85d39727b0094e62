"""Bending modes beyond ``model.modes``: the truth has N + count modes.

The strain gauges see the higher modes (ε = C_ε q over all modes), and the
hub feels them through the coupling h; the nominal N-mode model cannot.
"""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="extra_mode",
    kinds=("flexible_arm",),
    params=(ParamDef("count", "modes", lambda rig: (1, max(1, 10 - rig.model.modes)), integer=True),),
    apply=lambda truth, p, rig: replace(truth, extra_modes=int(p["count"])),
    physics="bending modes beyond model.modes",
)
