"""Controllers and estimators for the flexible arm and the SCARA (pure step objects).

``make_controller(name, rig, gains=, weights=)`` and ``controller_names(kind)``
are the entry points (``controllers.registry``); the rest is in
``controllers.lqg`` (LQR + observer/Kalman), ``controllers.pd``,
``controllers.scara`` and ``controllers.trajectories`` (setpoints).

Imports are lazy so that ``armlab --help`` (which imports ``controllers.cli``)
pays for neither numpy, the plant nor python-control.
"""

from __future__ import annotations

from typing import Any

__all__ = ["make_controller", "controller_names", "describe_controllers", "Controller", "GainError",
           "validate_arm_setpoint", "validate_scara_setpoint"]

_WHERE = {
    "make_controller": "controllers.registry", "controller_names": "controllers.registry",
    "describe_controllers": "controllers.registry", "Controller": "controllers.base",
    "GainError": "controllers.base", "validate_arm_setpoint": "controllers.trajectories",
    "validate_scara_setpoint": "controllers.trajectories",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'controllers' has no attribute {name!r}")
