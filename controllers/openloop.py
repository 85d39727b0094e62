"""Open-loop torque programmes for identification: a chirp, a PRBS, pulses (``open-loop``).

    τ[k] = clip(a · w[k] + c[k], ±peak_torque),
    c    = F(s) · (kp (θ_ref − θ) + kd (θ̇_ref − θ̇)),   F(s) = 1 / (1 + s/ω_f)²,  ω_f = 5 ω_c

w is one of ``plant.excitation``'s unit waveforms (the same sequences the
offline simulation and the identification tests use), played once from the
first step after the controller is installed; after it ends only the
centring term c is left, so the hub comes to rest. The centring PD is a weak
spring (default ω_c = 0.5 rad/s, ζ = 1 on J_T, well below a sweep's lowest
frequency) that keeps a free hub from drifting out of its soft limits. Any
feedback puts sensor noise into τ and biases the H₁ estimate S_uy/S_uu; the
two-pole low-pass F keeps the fed-back tachometer noise out of the sweep's
band (−55 dB at the first hub-free mode of the default arm), at a phase cost
of 2·atan(1/5) ≈ 23° at ω_c. ``centre_bandwidth = 0`` makes the programme
purely open loop (then the hub drifts with any torque offset).

Gains (all SI): ``signal`` (chirp | prbs | pulses | step | zero),
``amplitude`` N m (default as ``plant.excitation``: 1 % of the peak torque
for a chirp, 5 % for PRBS and steps, 30 % for pulses), ``duration`` s,
``f0``, ``f1`` Hz (chirp band), ``hold`` s (PRBS bit), ``seed`` (PRBS),
``centre_bandwidth`` rad/s. A new set of gains restarts the programme.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from controllers.base import Controller, GainError, check_keys, jsonable, positive
from controllers.pd import ArmPd, pd_gains

SIGNALS = ("chirp", "prbs", "pulses", "step", "zero")
MAX_DURATION = 600.0   # s: the programme is one preallocated array (8 bytes a sample)
DEFAULTS = {"signal": "chirp", "amplitude": None, "duration": 20.0, "f0": 0.5, "f1": 40.0,
            "hold": 0.02, "seed": 0, "centre_bandwidth": 0.5}
CENTRE_DAMPING = 1.0
FILTER_RATIO = 5.0     # ω_f / ω_c


class ArmOpenLoop(ArmPd):
    """A torque programme plus a weak, low-passed centring PD on θ (``open-loop``).

    The centring term is :class:`ArmPd`'s law (its gains, measurement buffers and state
    hand-over), passed through the two low-pass sections before the programme is added.
    """

    name = "open-loop"
    kind = "flexible_arm"

    def __init__(self, rig, **gains: Any):
        from controllers.armmodel import arm_design_model
        from plant.excitation import excitation

        g = dict(DEFAULTS)
        g.update(gains)
        wc = float(g["centre_bandwidth"])
        dm = arm_design_model(rig)
        super().__init__(rig, *pd_gains(dm.J_T, wc, CENTRE_DAMPING))
        self.settings = g
        self._a = 1.0 - math.exp(-FILTER_RATIO * wc * dm.h)     # exact discrete first-order section
        shape = {"f0": g["f0"], "f1": g["f1"]} if g["signal"] == "chirp" else (
            {"hold": g["hold"]} if g["signal"] == "prbs" else {})
        prog = excitation(rig, g["signal"], g["duration"], g["amplitude"], seed=int(g["seed"]), **shape)
        self.amplitude = float(np.max(np.abs(prog))) if prog.size else 0.0
        self._prog = np.ascontiguousarray(prog, dtype=float)
        self.k = 0                       # samples of the programme played
        self.z1 = self.z2 = 0.0          # the centring torque through the two low-pass sections, N m

    @property
    def playing(self) -> bool:
        return self.k < self._prog.shape[0]

    def step(self, y: np.ndarray, setpoint: np.ndarray) -> float:
        a = self._a
        self.z1 += a * (ArmPd.step(self, y, setpoint) - self.z1)   # the PD's (clipped) torque
        self.z2 += a * (self.z1 - self.z2)
        u = self.z2
        k = self.k
        if k < self._prog.shape[0]:
            u += self._prog[k]
            self.k = k + 1
        if u > self._umax:
            u = self._umax
        elif u < -self._umax:
            u = -self._umax
        self.u = u
        return u

    def reset(self, y: np.ndarray) -> None:
        super().reset(y)
        self.z1 = self.z2 = 0.0

    def transfer_state(self, old: Controller) -> None:
        super().transfer_state(old)
        # the previous torque fades through the filter into the centring term: no jump
        self.z1 = self.z2 = min(max(self.u, -self._umax), self._umax)

    def centring_poles(self) -> np.ndarray:
        """Continuous poles (1/s) of the rigid hub J_T with the filtered centring PD."""
        wf, J = FILTER_RATIO * self.settings["centre_bandwidth"], self.model.J_T
        if wf == 0.0:
            return np.zeros(2)
        # J s² (1 + s/ωf)² + kd s + kp = 0
        c = np.polymul([J, 0.0, 0.0], np.polymul([1 / wf, 1.0], [1 / wf, 1.0]))
        c[-2] += self.kd
        c[-1] += self.kp
        return np.roots(c)

    def gains(self) -> dict[str, Any]:
        return {"controller": self.name, **{k: v for k, v in self.settings.items() if k != "amplitude"},
                "amplitude": self.amplitude, "kp": self.kp, "kd": self.kd,
                "filter_rad_s": FILTER_RATIO * self.settings["centre_bandwidth"],
                "samples": int(self._prog.shape[0]), "played": int(self.k),
                "poles": jsonable(self.centring_poles()), "sample_time": self._h}

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "ArmOpenLoop":
        return ArmOpenLoop(self.rig, **validate_programme(self.rig, gains, self.settings))

    def with_weights(self, weights: Mapping[str, Any]) -> "ArmOpenLoop":
        return Controller.with_weights(self, weights)


def validate_programme(rig, gains: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The programme's settings from ``gains`` over ``base`` (defaults), each checked.

    Raises GainError naming the field, the value and the rule.
    """
    check_keys("gains", gains, tuple(DEFAULTS))
    g = dict(base or DEFAULTS)
    for k, v in gains.items():
        f = f"gains.{k}"
        if k == "signal":
            if v not in SIGNALS:
                raise GainError(f, v, f"must be one of {', '.join(SIGNALS)}")
            g[k] = v
        elif k == "amplitude":
            if v is None:
                g[k] = None
                continue
            a = positive(f, v)
            peak = rig.motor.peak_torque
            if a > peak:
                raise GainError(f, v, f"must be at most the motor's peak torque {peak:g} N m")
            g[k] = a
        elif k == "seed":
            g[k] = int(positive(f, v, integer=True, allow_zero=True))
        elif k == "centre_bandwidth":
            g[k] = positive(f, v, allow_zero=True)
        else:
            g[k] = positive(f, v)
    nyq = 0.5 * rig.sampling.rate
    if g["duration"] > MAX_DURATION:
        raise GainError("gains.duration", g["duration"], f"must be at most {MAX_DURATION:g} s")
    if g["duration"] * rig.sampling.rate < 2:
        raise GainError("gains.duration", g["duration"], f"must hold at least two samples at {rig.sampling.rate:g} Hz")
    if not g["f0"] < g["f1"] <= nyq:
        raise GainError("gains.f1", g["f1"], f"must lie above f0 = {g['f0']:g} Hz and at most the Nyquist "
                                              f"frequency {nyq:g} Hz")
    if g["hold"] < rig.sampling.period:
        raise GainError("gains.hold", g["hold"], f"must be at least one sample period {rig.sampling.period:g} s")
    if g["centre_bandwidth"] > 2 * math.pi * g["f0"]:
        raise GainError("gains.centre_bandwidth", g["centre_bandwidth"],
                        f"must stay below the sweep's lowest frequency 2π f0 = {2 * math.pi * g['f0']:.3g} rad/s")
    return g
