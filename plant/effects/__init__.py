"""The effect library (plant side): spec §3's effect ids.

``REGISTRY`` maps an id to its :class:`~plant.effects.base.EffectDef`. Adding an
effect: write ``plant/effects/<id>.py`` (parameters, ``apply`` and the physics
term), add it to ``_MODULES`` below, and give the analysis its signature in
``analysis/signatures/<id>.py``.

Every effect goes through :func:`register`: the built-ins (``_MODULES``), Python
plugins found under the entry-point group ``armlab.effects`` (loaded on first
use; an entry point names a module with ``EFFECT`` — the built-ins' interface —
and optionally an analysis ``SIGNATURE``, or an ``EffectDef`` itself), and user
effects from effect files (spec §3.2, ``plant.effects.user``; id ``user:NAME``).
A user effect registered again under the same id replaces the earlier
definition (a user edits the file and fits again): one process holds one
definition per id.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import threading
from typing import Any, Iterable, Mapping

from plant.effects.base import ArmTruth, Effect, EffectDef, ParamDef, ScaraTruth, parse_effect
from plant.errors import InputError

_MODULES = (
    "hub_coulomb_friction", "hub_viscous_friction", "modal_damping", "extra_mode",
    "tip_payload", "amplifier_lag", "torque_saturation", "sensor_delay", "gauge_offset",
    "base_tilt", "hub_compliance", "backlash",
    "joint_viscous_friction", "joint_coulomb_friction", "payload",
)

ENTRY_POINT_GROUP = "armlab.effects"
REGISTRY: dict[str, EffectDef] = {}
BUILTIN: tuple[str, ...] = _MODULES
#: analysis signatures that plugins bring along (id -> object), for ``analysis.signatures``
PLUGIN_SIGNATURES: dict[str, Any] = {}
_lock = threading.Lock()
_plugins_loaded = False


def register(edef: EffectDef, replace: bool = False) -> EffectDef:
    """Add an effect to the registry; an id already taken is refused unless ``replace``."""
    if not isinstance(edef, EffectDef):
        raise InputError(f"effect plugin: expected an EffectDef, got {type(edef).__name__}")
    with _lock:
        if edef.id in REGISTRY and not replace and REGISTRY[edef.id] is not edef:
            raise InputError(f"effect {edef.id!r}: already registered")
        REGISTRY[edef.id] = edef
    return edef


for _m in _MODULES:
    register(importlib.import_module(f"plant.effects.{_m}").EFFECT)


def load_plugins(force: bool = False) -> list[str]:
    """Register the effects of the ``armlab.effects`` entry points (once); returns the ids added."""
    global _plugins_loaded
    if _plugins_loaded and not force:
        return []
    _plugins_loaded = True
    added = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin must say which one, not sink every analysis
            raise InputError(f"effect plugin {ep.name!r} ({ep.value}): cannot load: {exc}") from exc
        edef = obj if isinstance(obj, EffectDef) else getattr(obj, "EFFECT", None)
        if not isinstance(edef, EffectDef):
            raise InputError(f"effect plugin {ep.name!r} ({ep.value}): expected a module with EFFECT "
                             "(an EffectDef) or an EffectDef")
        if edef.id in REGISTRY and edef.id in BUILTIN:
            raise InputError(f"effect plugin {ep.name!r}: id {edef.id!r} is a built-in effect")
        register(edef, replace=True)
        sig = getattr(obj, "SIGNATURE", None)
        if sig is not None:
            PLUGIN_SIGNATURES[edef.id] = sig
        added.append(edef.id)
    return added


def register_user(effects) -> list[EffectDef]:
    """Register user effects (``plant.effects.user.UserEffect``) under ``user:NAME``, replacing earlier ones."""
    return [register(ue.definition, replace=True) for ue in effects]


def effects_for(kind: str, user: bool = False) -> list[EffectDef]:
    """The effects that apply to a rig kind, in library order: built-ins and plugins (and user effects if ``user``)."""
    load_plugins()
    return [e for e in REGISTRY.values() if kind in e.kinds and (user or not e.id.startswith("user:"))]


def get_effect(effect_id: str, kind: str) -> EffectDef:
    load_plugins()
    e = REGISTRY.get(effect_id)
    if e is None or kind not in e.kinds:
        ids = ", ".join(x.id for x in effects_for(kind, user=True))
        if effect_id.startswith("user:"):
            raise InputError(f"effect {effect_id!r}: no such user effect is loaded (give its file with "
                             f"--effects FILE.toml); known: {ids}")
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


__all__ = ["REGISTRY", "ENTRY_POINT_GROUP", "load_plugins", "register", "register_user", "ArmTruth", "ScaraTruth", "Effect", "EffectDef", "ParamDef",
           "apply_effects", "effects_for", "get_effect", "nominal_truth", "parse_effect"]
