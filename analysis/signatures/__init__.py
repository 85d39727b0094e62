"""Analysis side of the effect library: one module per effect id (see ``base``).

Adding an effect: ``plant/effects/<id>.py`` (physics, bounds), its entry in
``plant/effects/__init__.py``, and ``analysis/signatures/<id>.py`` listed in
``_MODULES`` here.
"""

from __future__ import annotations

import importlib

from analysis.signatures.base import Context, Signature

_MODULES = (
    "hub_coulomb_friction", "hub_viscous_friction", "modal_damping", "extra_mode", "tip_payload",
    "amplifier_lag", "torque_saturation", "sensor_delay", "gauge_offset", "base_tilt",
    "hub_compliance", "backlash",
    "joint_viscous_friction", "joint_coulomb_friction", "payload",
)

SIGNATURES: dict[str, Signature] = {}
for _m in _MODULES:
    try:
        SIGNATURES[_m] = importlib.import_module(f"analysis.signatures.{_m}").SIGNATURE
    except ModuleNotFoundError as exc:  # pragma: no cover - a missing module is a bug
        if exc.name != f"analysis.signatures.{_m}":
            raise

__all__ = ["SIGNATURES", "Context", "Signature"]
