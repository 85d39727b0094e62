"""PD (optionally PID) on the hub angle of the flexible arm: the simplest baseline.

    τ = clip(kp (θ_ref − θ) + kd (θ̇_ref − θ̇) + ki ∫(θ_ref − θ) dt, ±peak_torque)

with θ and θ̇ the encoder and tachometer readings (collocated, no model).
The derivative acts on the measured rate, not on the error, so a step of
the reference gives no derivative kick. The integral (ki > 0 only) stops
while the command is saturated in the direction of the error (conditional
integration: anti-windup) and is bounded to ki·∫ ≤ peak torque.

Gains are SI: kp N m/rad, kd N m s/rad, ki N m/(rad s). Weights design a
rigid-body PD on the total inertia J_T: kp = J_T ω², kd = 2ζωJ_T.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from controllers.armmodel import arm_design_model
from controllers.base import Controller, GainError, check_keys, jsonable, positive, stability_margin
from controllers.lqr import continuous_poles

# Default: ω = 6 rad/s, ζ = 0.7 on J_T ≈ 0.18 kg m² (rise time ≈ 0.3 s
# in the rigid approximation; the light hub makes the beam ring at ~2 Hz).
BANDWIDTH = 6.0
DAMPING = 0.7


def pd_gains(J: float, bandwidth: float, damping: float) -> tuple[float, float]:
    """(kp, kd) placing the rigid-body poles at s² + 2ζωs + ω² on inertia J (kg m²)."""
    return J * bandwidth**2, 2.0 * damping * bandwidth * J


class ArmPd(Controller):
    """PD/PID on θ (``pd``)."""

    name = "pd"
    kind = "flexible_arm"

    def __init__(self, rig, kp: float | None = None, kd: float | None = None, ki: float = 0.0,
                 weights: dict | None = None, forced: bool = False):
        super().__init__(rig)
        self.model = dm = arm_design_model(rig)
        if kp is None or kd is None:
            kp, kd = pd_gains(dm.J_T, BANDWIDTH, DAMPING)
            weights = {"bandwidth": BANDWIDTH, "damping": DAMPING}
        self.kp, self.kd, self.ki = float(kp), float(kd), float(ki)
        self.weights = weights
        self.forced = forced
        self._h = dm.h
        self._umax = dm.u_max
        self._y = np.zeros(dm.Y.shape[1])
        self._eps = self._y[2:]
        self._pinv = np.ascontiguousarray(dm.pinv)
        self._q = np.zeros(dm.n_modes)
        self.integral = 0.0  # ∫(θ_ref − θ) dt, rad s
        self.u = 0.0
        self.setpoint = 0.0

    def step(self, y: np.ndarray, setpoint: np.ndarray) -> float:
        sp = setpoint[0]
        e = sp - y[0]
        rate = setpoint[1] if setpoint.shape[0] > 1 else 0.0
        u = self.kp * e + self.kd * (rate - y[1]) + self.ki * self.integral
        if self.ki > 0.0:
            sat = u > self._umax or u < -self._umax
            if not sat or (u > 0.0) != (e > 0.0):
                self.integral += e * self._h
                lim = self._umax / self.ki
                if self.integral > lim:
                    self.integral = lim
                elif self.integral < -lim:
                    self.integral = -lim
        if u > self._umax:
            u = self._umax
        elif u < -self._umax:
            u = -self._umax
        self._y[:] = y
        self.setpoint = sp
        self.u = u
        return u

    @property
    def q_measured(self) -> np.ndarray:
        np.dot(self._pinv, self._eps, out=self._q)
        return self._q

    def reset(self, y: np.ndarray) -> None:
        self._y[:] = y
        self.integral = 0.0

    @property
    def last_y(self) -> np.ndarray:
        """The measurement of the last step (or of ``reset``)."""
        return self._y

    def transfer_state(self, old: Controller) -> None:
        self.u = float(getattr(old, "u", 0.0))
        self.setpoint = float(getattr(old, "setpoint", 0.0))
        y = getattr(old, "last_y", None)
        if y is not None and getattr(old, "kind", None) == self.kind:
            self._y[:] = y
        if isinstance(old, ArmPd):
            self.integral = old.integral
        if self.ki > 0.0:
            # bumpless: choose ∫ so that the first command equals the last one
            e = self.setpoint - self._y[0]
            pd = self.kp * e - self.kd * self._y[1]
            lim = self._umax / self.ki
            self.integral = min(max((self.u - pd) / self.ki, -lim), lim)

    # ---- gains
    def _eigs(self, kp: float, kd: float, ki: float) -> np.ndarray:
        """Closed loop of the linear arm with this law (+ the integrator state)."""
        dm = self.model
        n = dm.n
        N1 = dm.n_modes + 1
        A = np.zeros((n + 1, n + 1))
        A[:n, :n] = dm.A
        A[:n, :n] -= dm.B @ (kp * np.eye(1, n, 0) + kd * np.eye(1, n, N1))
        A[:n, n] = dm.B[:, 0] * ki
        A[n, 0] = -dm.h  # ∫ of the error −θ (regulation to θ_ref = 0)
        A[n, n] = 1.0
        return np.linalg.eigvals(A if ki > 0.0 else A[:n, :n])

    def gains(self) -> dict[str, Any]:
        eigs = self._eigs(self.kp, self.kd, self.ki)
        return {"controller": self.name, "kp": self.kp, "kd": self.kd, "ki": self.ki,
                "weights": self.weights, "max_eigenvalue_magnitude": float(np.max(np.abs(eigs))),
                "poles": jsonable(continuous_poles(eigs, self._h)), "sample_time": self._h, "forced": self.forced}

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "ArmPd":
        check_keys("gains", gains, ("kp", "kd", "ki"))
        g = {"kp": self.kp, "kd": self.kd, "ki": self.ki}
        for k in gains:
            g[k] = positive(f"gains.{k}", _scalar(f"gains.{k}", gains[k]), allow_zero=True)
        rho = stability_margin("gains", self._eigs(g["kp"], g["kd"], g["ki"]), force)
        return ArmPd(self.rig, g["kp"], g["kd"], g["ki"], weights=None, forced=rho >= 1.0)

    def with_weights(self, weights: Mapping[str, Any]) -> "ArmPd":
        check_keys("weights", weights, ("bandwidth", "damping"))
        w = dict(self.weights or {"bandwidth": BANDWIDTH, "damping": DAMPING})
        for k in weights:
            w[k] = positive(f"weights.{k}", _scalar(f"weights.{k}", weights[k]))
        kp, kd = pd_gains(self.model.J_T, w["bandwidth"], w["damping"])
        stability_margin("weights", self._eigs(kp, kd, self.ki), False)
        return ArmPd(self.rig, kp, kd, self.ki, weights=w)


def _scalar(field: str, v: Any) -> Any:
    """A number, or a one-element list of one (REST clients send [5.0] as often as 5.0)."""
    if isinstance(v, (list, tuple)) and len(v) == 1:
        v = v[0]
    if isinstance(v, (list, tuple, dict)):
        raise GainError(field, v, "must be one number")
    return v
