"""A zero-torque stand-in for the ``controllers`` contract (crash test only).

``controller_names(kind)``, ``make_controller(name, rig, gains=, weights=)``;
the controller's ``step(y, setpoint)`` returns zeros (a gravity hold for the
SCARA quill), ``gains()`` is empty. Importable by the spawned loop process.
"""

from __future__ import annotations

import numpy as np

from plant.errors import InputError


def controller_names(kind: str) -> list[str]:
    return ["zero"]


class Zero:
    estimate = None
    q_measured = None

    def __init__(self, rig):
        arm = rig.kind == "flexible_arm"
        self._u = np.zeros(1 if arm else 3)
        if not arm:
            self._u[2] = rig.link3.mass * rig.gravity

    def step(self, y, setpoint):
        return self._u

    def reset(self, y):
        pass

    def gains(self):
        return {}


def make_controller(name, rig, *, gains=None, weights=None):
    if name != "zero" or gains or weights:
        raise InputError(f"controller = {name!r}: the stand-in knows only 'zero', without gains or weights")
    return Zero(rig)
