"""The SCARA as seen by the analysis: a model family over one record.

The SCARA measures its whole state (joint angles and rates), so each
prediction window starts from the measured state and runs the plant kernel
(``plant.scara.kernel``) open loop under the measured commands; no filter is
needed. The torque residual for signatures is the inverse-dynamics residual
τ − D(q)q̈ − h(q, q̇) − g(q) with q̈ from the smoothed measured rates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from analysis.data import Data
from analysis.predictor import scara_predict
from plant.effects import Effect, apply_effects
from plant.effects.base import ScaraTruth
from plant.effects.sensor_delay import delay_rows
from plant.rig import ScaraRig
from plant.scara import kernel as sk
from plant.scara.dynamics import inverse_dynamics, scara_params

HORIZON_S = 0.2
BURN_S = 0.05


@dataclass(frozen=True, eq=False)
class Evaluation:
    cost: float
    cost_channels: np.ndarray
    cost_halves: np.ndarray
    residual: np.ndarray
    pred: np.ndarray
    innov: np.ndarray
    states: np.ndarray
    truth: ScaraTruth


class ScaraFamily:
    kind = "scara"

    def __init__(self, rig: ScaraRig, data: Data, horizon_s: float = HORIZON_S, burn_s: float = BURN_S):
        self.rig = self.rig_file = rig
        self.nominal = None
        self.data = data
        self.horizon = max(10, int(round(horizon_s / data.h)))
        self.burn = min(int(round(burn_s / data.h)), data.n // 4)
        self.U = np.ascontiguousarray(data.U)
        self.Y = np.ascontiguousarray(data.Y)
        self.nsub = sk.default_substeps(rig, data.h)
        self.half = self.burn + (data.n - self.burn) // 2
        # windows start from the measured state with its rates smoothed (the rate noise
        # would otherwise integrate into every window's angle error)
        win = max(5, int(0.01 / data.h) | 1)
        self.Y0 = self.Y.copy()
        self.Y0[:, 3:] = savgol_filter(self.Y[:, 3:], win, 2, axis=0)

    def truth(self, effects: list[Effect]) -> ScaraTruth:
        return apply_effects(self.rig, effects, ScaraTruth())

    def _inputs(self, truth: ScaraTruth) -> np.ndarray:
        if truth.sensor_delay <= 0.0:
            return self.U
        out = np.empty_like(self.U)
        delay_rows(self.U, truth.sensor_delay / self.data.h, out)
        return out

    def evaluate(self, effects: list[Effect] | ScaraTruth) -> Evaluation:
        truth = effects if isinstance(effects, ScaraTruth) else self.truth(effects)
        params = sk.pack_params(self.rig, payload=truth.payload, viscous=truth.viscous, coulomb=truth.coulomb)
        U = self._inputs(truth)
        # with a sensor delay the measured state at s is the truth at s − d: start the window there
        Y = self.Y
        pred = np.empty_like(Y)
        scara_predict(params, self.Y0, U, self.data.h, self.nsub, self.horizon, self.burn, pred)
        r = (Y[self.burn:] - pred[self.burn:]) / self.data.scale
        r2 = r * r
        ch = r2.mean(axis=0)
        k = self.half - self.burn
        return Evaluation(float(ch.mean()), ch, np.array([r2[:k].mean(), r2[k:].mean()]), r.ravel(),
                          pred, Y - pred, Y, truth)

    def free_run(self, ev: Evaluation) -> np.ndarray:
        params = sk.pack_params(self.rig, payload=ev.truth.payload, viscous=ev.truth.viscous,
                                coulomb=ev.truth.coulomb)
        X = sk.simulate(params, self.Y0[self.burn].copy(), self._inputs(ev.truth)[self.burn:], self.data.h, self.nsub)
        out = np.array(ev.pred, copy=True)
        out[self.burn:] = X[:-1]
        return out


def torque_residual(family: ScaraFamily, ev=None) -> dict[str, np.ndarray]:
    """Inverse-dynamics residual of the nominal model: τ − D(q)q̈ − h − g, (n, 3)."""
    data = family.data
    q, qd = data.Y[:, :3], data.Y[:, 3:]
    win = max(5, int(0.02 / data.h) | 1)
    qd_s = savgol_filter(qd, win, 3, axis=0)
    qdd = savgol_filter(qd, win, 3, deriv=1, delta=data.h, axis=0)
    p = scara_params(family.rig)
    tau_model = np.array([inverse_dynamics(q[i], qd_s[i], qdd[i], p) for i in range(0, data.n)])
    return {"tau_res": data.U - tau_model, "qd": qd_s, "qdd": qdd}
