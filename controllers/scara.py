"""Joint controllers of the SCARA "Chula 2": computed torque and independent-joint PID.

Joint coordinates q = [θ₁, θ₂, d₃] (rad, rad, m), measurement
y = [q, q̇] (6,), command u = [τ₁, τ₂, f₃] (N m, N m, N) clipped to
``rig.limits`` (tau1, tau2, f3).

- ``computed-torque``: u = D(q) (q̈_r + K_d (q̇_r − q̇) + K_p (q_r − q))
  + h(q, q̇) + g(q), the model of physics-notes.md §5 (5.3) (corrected
  seed: §6 S4–S7). With an exact model the joint errors obey
  ë + K_d ė + K_p e = 0; K_p in 1/s², K_d in 1/s.
- ``pid``: u_j = k_p,j e_j + k_i,j ∫e_j + k_d,j (q̇_r,j − q̇_j) + g_j, with
  the quill's weight m₃g as the only model term (gravity compensation on
  d₃); gains in N m/rad … N/m. Anti-windup: the integral stops while its
  joint is saturated in the direction of its error, and |k_i ∫e| ≤ limit.

Reference: setpoint (3,) joint positions, or (9,) [q_r, q̇_r, q̈_r] from a
trajectory. From (3,), q̇_r and q̈_r are backward differences of the
samples (lag h/2 and h: 0.5 ms and 1 ms at 1 kHz), available from the third
sample on; a jump (a step) is recognised by an acceleration ten times
beyond what the torque limits allow and gets no feed-forward.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from controllers.base import Controller, GainError, check_keys, jsonable, matrix, stability_margin
from controllers import kernels
from controllers.lqr import continuous_poles
from plant.rig import ScaraRig
from plant.scara.dynamics import scara_params

# Computed torque: error dynamics ω = 30 rad/s, ζ = 1 on every joint.
CT_BANDWIDTH = (30.0, 30.0, 30.0)
CT_DAMPING = (1.0, 1.0, 1.0)
# PID: ω = 20 rad/s, ζ = 1 on each joint's largest inertia, integral time 10/ω.
PID_BANDWIDTH = (20.0, 20.0, 20.0)
PID_DAMPING = (1.0, 1.0, 1.0)
PID_INTEGRAL_RATIO = 0.1  # ki = kp · ratio · ω
# A differenced reference acceleration above this many times the largest
# acceleration the torque limits allow is a jump, not a motion.
_JUMP_FACTOR = 10.0


def joint_inertias(rig: ScaraRig) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest diagonal inertia of each joint over the θ₂ limits, (3,) each.

    D₁₁ = A + C + 2B cos θ₂ (kg m²), D₂₂ = C (kg m²), D₃₃ = m₃ (kg).
    """
    p = scara_params(rig)
    lo, hi = rig.limits.theta2
    c = [math.cos(lo), math.cos(hi)] + ([1.0] if lo <= 0.0 <= hi else [])
    d11 = [p.A + p.C + 2 * p.B * ci for ci in c]
    return np.array([min(d11), p.C, p.m3]), np.array([max(d11), p.C, p.m3])


def _loop_eigs(kp: float, kd: float, ki: float, J: float, h: float) -> np.ndarray:
    """One joint as J ë = u, sampled with ZOH, under PID on (∫e, e, ė); eigenvalues."""
    Phi = np.array([[1.0, h], [0.0, 1.0]])
    Gam = np.array([h * h / 2, h]) / J
    A = np.zeros((3, 3))
    A[0, 0], A[0, 1] = 1.0, h           # ∫e += e h
    A[1:, 1:] = Phi - np.outer(Gam, [kp, kd])
    A[1:, 0] = -Gam * ki
    return np.linalg.eigvals(A if ki != 0.0 else A[1:, 1:])


class _ScaraController(Controller):
    kind = "scara"

    def __init__(self, rig: ScaraRig):
        if not isinstance(rig, ScaraRig):
            raise GainError("rig", getattr(rig, "name", rig), f"the {self.name} controller needs a SCARA rig")
        super().__init__(rig)
        p = scara_params(rig)
        self._h = rig.sampling.period
        self._P = np.array([p.A, p.B, p.C, p.m3, p.gravity, self._h])
        lim = rig.limits
        self._lim = np.array([lim.tau1, lim.tau2, lim.f3])
        Jmin, _ = joint_inertias(rig)
        self._acc_jump = _JUMP_FACTOR * self._lim / Jmin
        self._u = np.zeros(3)
        self._S = np.zeros(kernels.S_LEN)   # reference history, reference and state used, integral
        self._views()

    def _views(self) -> None:
        S = self._S
        self._prev, self._prev2 = S[kernels.S_PREV:kernels.S_PREV + 3], S[kernels.S_PREV2:kernels.S_PREV2 + 3]
        self._ref = S[kernels.S_REF:kernels.S_REF + 9]     # [q_r, q̇_r, q̈_r]
        self._x = S[kernels.S_X:kernels.S_X + 6]           # [q, q̇]
        self.integral = S[kernels.S_INT:kernels.S_INT + 3]  # ∫e dt (PID), rad s, rad s, m s

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for k in ("_prev", "_prev2", "_ref", "_x", "integral"):
            del state[k]  # views of _S: rebuilt on load
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views()

    @property
    def setpoint(self) -> np.ndarray:
        """The position reference of the last step, (3,)."""
        return self._ref[:3]

    @property
    def estimate(self) -> np.ndarray:
        return self._x

    @property
    def reference(self) -> np.ndarray:
        """The reference of the last step, [q_r, q̇_r, q̈_r] (9,)."""
        return self._ref

    def reset(self, y: np.ndarray) -> None:
        self._x[:] = y[:6]
        self._S[kernels.S_HIST] = 0.0

    def transfer_state(self, old: Controller) -> None:
        if isinstance(old, _ScaraController):
            self._S[:kernels.S_INT] = old._S[:kernels.S_INT]
            self._u[:] = old._u

    def _vec(self, field: str, value: Any) -> np.ndarray:
        return matrix(field, value, (3,))


class ComputedTorque(_ScaraController):
    """Computed-torque control with PD on the joint error (``computed-torque``)."""

    name = "computed-torque"

    def __init__(self, rig: ScaraRig, kp=None, kd=None, weights: dict | None = None, forced: bool = False):
        super().__init__(rig)
        if kp is None or kd is None:
            weights = {"bandwidth": list(CT_BANDWIDTH), "damping": list(CT_DAMPING)}
            kp, kd = self._design(weights)
        self.kp, self.kd = tuple(map(float, kp)), tuple(map(float, kd))
        self._G = np.array([self.kp, self.kd, self._lim, self._acc_jump])
        self.weights, self.forced = weights, forced

    @staticmethod
    def _design(w: Mapping[str, Any]) -> tuple[list[float], list[float]]:
        om, ze = w["bandwidth"], w["damping"]
        return [o * o for o in om], [2.0 * z * o for z, o in zip(ze, om)]

    def step(self, y: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        kernels.computed_torque_step(self._P, self._G, y, setpoint, self._S, self._u)
        return self._u

    def _eigs(self, kp, kd) -> np.ndarray:
        return np.concatenate([_loop_eigs(kp[j], kd[j], 0.0, 1.0, self._h) for j in range(3)])

    def gains(self) -> dict[str, Any]:
        eigs = self._eigs(self.kp, self.kd)
        return {"controller": self.name, "kp": list(self.kp), "kd": list(self.kd), "weights": self.weights,
                "joints": ["theta1", "theta2", "d3"], "max_eigenvalue_magnitude": float(np.max(np.abs(eigs))),
                "poles": jsonable(continuous_poles(eigs, self._h)), "sample_time": self._h, "forced": self.forced}

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "ComputedTorque":
        check_keys("gains", gains, ("kp", "kd"))
        kp = self._vec("gains.kp", gains["kp"]) if "kp" in gains else np.array(self.kp)
        kd = self._vec("gains.kd", gains["kd"]) if "kd" in gains else np.array(self.kd)
        rho = stability_margin("gains", self._eigs(kp, kd), force)
        return ComputedTorque(self.rig, kp, kd, weights=None, forced=rho >= 1.0)

    def with_weights(self, weights: Mapping[str, Any]) -> "ComputedTorque":
        check_keys("weights", weights, ("bandwidth", "damping"))
        w = dict(self.weights or {"bandwidth": list(CT_BANDWIDTH), "damping": list(CT_DAMPING)})
        for k in weights:
            a = self._vec(f"weights.{k}", weights[k])
            if (a <= 0).any():
                raise GainError(f"weights.{k}", weights[k], "must be three numbers > 0")
            w[k] = a.tolist()
        kp, kd = self._design(w)
        stability_margin("weights", self._eigs(kp, kd), False)
        return ComputedTorque(self.rig, kp, kd, weights=w)


class JointPid(_ScaraController):
    """Independent-joint PID with gravity compensation on d₃ (``pid``)."""

    name = "pid"

    def __init__(self, rig: ScaraRig, kp=None, ki=None, kd=None, weights: dict | None = None,
                 forced: bool = False):
        super().__init__(rig)
        self._Jmin, self._Jmax = joint_inertias(rig)
        if kp is None or ki is None or kd is None:
            weights = {"bandwidth": list(PID_BANDWIDTH), "damping": list(PID_DAMPING),
                       "integral_ratio": PID_INTEGRAL_RATIO}
            kp, ki, kd = self._design(weights)
        self.kp, self.ki, self.kd = (tuple(map(float, g)) for g in (kp, ki, kd))
        self._gff = np.array([0.0, 0.0, self._P[3] * self._P[4]])  # m₃g on d₃
        self._G = np.array([self.kp, self.ki, self.kd, self._gff, self._lim, self._acc_jump])
        self.weights, self.forced = weights, forced

    def _design(self, w: Mapping[str, Any]) -> tuple[list[float], list[float], list[float]]:
        J, om, ze, ratio = self._Jmax, w["bandwidth"], w["damping"], float(w["integral_ratio"])
        kp = [J[j] * om[j] ** 2 for j in range(3)]
        return kp, [kp[j] * ratio * om[j] for j in range(3)], [2.0 * ze[j] * om[j] * J[j] for j in range(3)]

    def step(self, y: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        kernels.joint_pid_step(self._P, self._G, y, setpoint, self._S, self._u)
        return self._u

    def reset(self, y: np.ndarray) -> None:
        super().reset(y)
        self.integral[:] = 0.0

    def transfer_state(self, old: Controller) -> None:
        super().transfer_state(old)
        if not isinstance(old, _ScaraController):
            return
        for j in range(3):
            ki, L = self.ki[j], self._lim[j]
            if ki <= 0.0:
                self.integral[j] = 0.0
                continue
            # bumpless: the integral that makes this law give the last command
            e = old.setpoint[j] - old._x[j]
            pd = self.kp[j] * e + self.kd[j] * (old._ref[3 + j] - old._x[3 + j]) + self._gff[j]
            self.integral[j] = min(max((old._u[j] - pd) / ki, -L / ki), L / ki)

    def _eigs(self, kp, ki, kd) -> np.ndarray:
        out = [_loop_eigs(kp[j], kd[j], ki[j], J, self._h) for j in range(3) for J in (self._Jmin[j], self._Jmax[j])]
        return np.concatenate(out)

    def gains(self) -> dict[str, Any]:
        eigs = self._eigs(self.kp, self.ki, self.kd)
        return {"controller": self.name, "kp": list(self.kp), "ki": list(self.ki), "kd": list(self.kd),
                "weights": self.weights, "joints": ["theta1", "theta2", "d3"],
                "max_eigenvalue_magnitude": float(np.max(np.abs(eigs))),
                "poles": jsonable(continuous_poles(eigs, self._h)), "sample_time": self._h, "forced": self.forced}

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "JointPid":
        check_keys("gains", gains, ("kp", "ki", "kd"))
        g = {k: (self._vec(f"gains.{k}", gains[k]) if k in gains else np.array(getattr(self, k)))
             for k in ("kp", "ki", "kd")}
        rho = stability_margin("gains", self._eigs(g["kp"], g["ki"], g["kd"]), force)
        return JointPid(self.rig, g["kp"], g["ki"], g["kd"], weights=None, forced=rho >= 1.0)

    def with_weights(self, weights: Mapping[str, Any]) -> "JointPid":
        check_keys("weights", weights, ("bandwidth", "damping", "integral_ratio"))
        w = dict(self.weights or {"bandwidth": list(PID_BANDWIDTH), "damping": list(PID_DAMPING),
                                  "integral_ratio": PID_INTEGRAL_RATIO})
        for k in weights:
            if k == "integral_ratio":
                v = matrix("weights.integral_ratio", weights[k], (1,))[0]
                if v < 0:
                    raise GainError("weights.integral_ratio", weights[k], "must be a number >= 0")
                w[k] = float(v)
                continue
            a = self._vec(f"weights.{k}", weights[k])
            if (a <= 0).any():
                raise GainError(f"weights.{k}", weights[k], "must be three numbers > 0")
            w[k] = a.tolist()
        kp, ki, kd = self._design(w)
        stability_margin("weights", self._eigs(kp, ki, kd), False)
        return JointPid(self.rig, kp, ki, kd, weights=w)
