"""The effect library (plant side): spec §3's effect ids.

``REGISTRY`` maps an id to its :class:`~plant.effects.base.EffectDef`. Adding an
effect: write ``plant/effects/<id>.py`` (parameters, ``apply`` and the physics
term), add it to ``_MODULES`` below, and give the analysis its signature in
``analysis/signatures/<id>.py``.
"""

from __future__ import annotations

import importlib
from typing import Iterable, Mapping

from plant.effects.base import ArmTruth, Effect, EffectDef, ParamDef, ScaraTruth, parse_effect
from plant.errors import InputError

_MODULES = (
    "hub_coulomb_friction", "hub_viscous_friction", "modal_damping", "extra_mode",
    "tip_payload", "amplifier_lag", "torque_saturation", "sensor_delay", "gauge_offset",
    "base_tilt", "hub_compliance", "backlash",
    "joint_viscous_friction", "joint_coulomb_friction", "payload",
)

REGISTRY: Mapping[str, EffectDef] = {
    m: importlib.import_module(f"plant.effects.{m}").EFFECT for m in _MODULES
}


def effects_for(kind: str) -> list[EffectDef]:
    """The effects that apply to a rig kind, in library order."""
    return [e for e in REGISTRY.values() if kind in e.kinds]


def get_effect(effect_id: str, kind: str) -> EffectDef:
    e = REGISTRY.get(effect_id)
    if e is None or kind not in e.kinds:
        ids = ", ".join(x.id for x in effects_for(kind))
        raise InputError(f"effect {effect_id!r}: unknown for a {kind} rig; known: {ids}")
    return e


def nominal_truth(rig) -> ArmTruth | ScaraTruth:
    return ArmTruth() if rig.kind == "flexible_arm" else ScaraTruth()


def apply_effects(rig, effects: Iterable[Effect], truth=None):
    """The truth description of ``rig`` with ``effects`` added (validated)."""
    truth = nominal_truth(rig) if truth is None else truth
    seen: set[str] = set()
    for eff in effects:
        d = get_effect(eff.id, rig.kind)
        if eff.id in seen:
            raise InputError(f"effect {eff.id!r} given twice")
        seen.add(eff.id)
        truth = d.apply(truth, d.validate(eff.params, rig), rig)
    return truth


__all__ = ["REGISTRY", "ArmTruth", "ScaraTruth", "Effect", "EffectDef", "ParamDef",
           "apply_effects", "effects_for", "get_effect", "nominal_truth", "parse_effect"]
