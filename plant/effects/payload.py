"""SCARA: an unknown mass at the end effector, carried by the quill.

It adds to m₃ in A, B, C and in the quill's weight (physics-notes §5, (5.3)).
"""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef

EFFECT = EffectDef(
    id="payload",
    kinds=("scara",),
    params=(ParamDef("mass", "kg", lambda rig: (0.0, 50.0)),),
    apply=lambda truth, p, rig: replace(truth, payload=p["mass"]),
    physics="unknown mass at the end effector",
)
