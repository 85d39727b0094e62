"""A zero/PD stand-in for ``controllers`` (the real package is being written).

Same contract as ``controllers``: ``make_controller(name, rig, gains=, weights=)``,
``controller_names(kind)``; controllers with ``step(y, setpoint)`` (clipped,
no allocation), ``gains()``, ``with_gains()``, ``with_weights()``,
``transfer_state()``, ``reset()``. Used only by the server tests until
``controllers/registry.py`` lands.
"""

from __future__ import annotations

import numpy as np

from plant.errors import InputError


def controller_names(kind: str) -> list[str]:
    """The contract's names; every one is a PD law here."""
    return ["pd", "lqr", "lqr-kalman", "lqr-finite"] if kind == "flexible_arm" else ["computed-torque", "pid"]


class PD:
    estimate = None
    q_measured = None

    def __init__(self, rig, kp, kd, name="pd"):
        self.rig, self.name = rig, name
        arm = rig.kind == "flexible_arm"
        self.n = 1 if arm else 3
        self.kp, self.kd = np.asarray(kp, float).reshape(self.n), np.asarray(kd, float).reshape(self.n)
        self.lim = np.array([rig.motor.peak_torque]) if arm else np.array([rig.limits.tau1, rig.limits.tau2,
                                                                             rig.limits.f3])
        self.ff = np.zeros(self.n)
        if not arm:
            self.ff[2] = rig.link3.mass * rig.gravity
        self._u = np.zeros(self.n)
        self.steps = 0

    def step(self, y, setpoint):
        n = self.n
        np.subtract(setpoint[:n], y[:n], out=self._u)
        self._u *= self.kp
        self._u -= self.kd * y[n if n == 1 else 3:(n if n == 1 else 3) + n]
        self._u += self.ff
        np.clip(self._u, -self.lim, self.lim, out=self._u)
        self.steps += 1
        return self._u

    def reset(self, y):
        pass

    def gains(self):
        return {"kp": self.kp.tolist(), "kd": self.kd.tolist()}

    def with_gains(self, gains, force=False):
        return make_controller(self.name, self.rig, gains=gains)

    def with_weights(self, weights):
        raise InputError("weights: the pd controller is not designed from weights; give gains")

    def transfer_state(self, old):
        self.steps = old.steps


def make_controller(name, rig, *, gains=None, weights=None):
    if name not in controller_names(rig.kind):
        raise InputError(f"controller = {name!r}: unknown; known: {', '.join(controller_names(rig.kind))}")
    if weights is not None:
        raise InputError("weights: the pd controller is not designed from weights; give gains")
    n = 1 if rig.kind == "flexible_arm" else 3
    g = {"kp": [2.0] * n if n == 1 else [800.0, 300.0, 3000.0], "kd": [0.3] * n if n == 1 else [80.0, 30.0, 150.0]}
    for k, v in (gains or {}).items():
        if k not in g:
            raise InputError(f"gains.{k}: unknown gain; the pd controller has kp and kd")
        a = np.asarray(v, dtype=float) if isinstance(v, (list, int, float)) else None
        if a is None or a.size != n:
            raise InputError(f"gains.{k} = {v!r}: must be {n} number(s)")
        if (a < 0).any():
            raise InputError(f"gains.{k} = {v!r}: must be >= 0 (negative gains destabilise the loop)")
        g[k] = a.reshape(n).tolist()
    return PD(rig, g["kp"], g["kd"], name)
