"""The SCARA as seen by the analysis: a model family over one record.

The SCARA measures its whole state (joint angles and rates), so each
prediction window starts from the measured state and runs the plant kernel
(``plant.scara.kernel``) open loop under the measured commands; no filter is
needed. The torque residual for signatures is the inverse-dynamics residual
τ − D(q)q̈ − h(q, q̇) − g(q) with q̈ from the smoothed measured rates.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from analysis.data import Data
from analysis.predictor import Evaluation, scara_predict
from plant.effects import Effect, apply_effects
from plant.effects.base import ScaraTruth
from plant.effects.sensor_delay import delay_rows
from plant.rig import ScaraRig
from plant.scara import kernel as sk
from plant.scara.dynamics import inverse_dynamics, scara_params

HORIZON_S = 0.2
BURN_S = 0.05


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
        self._reg = None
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
        return Evaluation.from_errors(r, self.half - self.burn, pred, Y - pred, Y, truth, None,
                                      Y[self.burn:], self.data.scale)

    def regression(self, ids: list[str]) -> dict[str, np.ndarray]:
        """Linear estimates of effect vectors (see :func:`regression`)."""
        return regression(self, ids)

    def free_run(self, ev: Evaluation) -> np.ndarray:
        out = np.array(ev.pred, copy=True)
        out[self.burn:] = self._simulate(ev.truth, self.Y0[self.burn], self.burn)[self.burn:]
        return out

    def _simulate(self, truth: ScaraTruth, x0: np.ndarray, start: int) -> np.ndarray:
        params = sk.pack_params(self.rig, payload=truth.payload, viscous=truth.viscous, coulomb=truth.coulomb)
        X = sk.simulate(params, np.array(x0, float), self._inputs(truth)[start:], self.data.h, self.nsub)
        out = np.zeros_like(self.Y)
        out[start:] = X[:-1]
        return out

    def whiteness_residual(self, ev: Evaluation, start: int) -> np.ndarray:
        """(m, n_y) what the residual tests judge: the k-step error with each window's offset and slope removed.

        No filter gives the SCARA one-step innovations: every window starts from the measured
        (rate-smoothed) state, and that start's noise propagates over the window as an offset
        and a slope (δx₀ + t δẋ₀) even for the exact model — a pattern of the start, not of the
        model. A missing force bends the error within the window (t² in position), and stays.
        """
        e = self.Y[start:] - ev.pred[start:]
        s = np.arange(start, self.Y.shape[0])
        window = np.where(s < self.burn, -1, (s - self.burn) // self.horizon)
        out = np.empty_like(e)
        for w in np.unique(window):
            m = window == w
            k = np.arange(int(m.sum()), dtype=float)
            X = np.column_stack([np.ones_like(k), k]) if k.size > 2 else np.ones((k.size, 1))
            coef, *_ = np.linalg.lstsq(X, e[m], rcond=None)
            out[m] = e[m] - X @ coef
        return out

    @staticmethod
    def filter_time_constant(ev: Evaluation) -> None:
        """No filter: every window starts from the measured state."""
        return None

    # the verdict's free run (analysis.verdict.free_run_check): the state is measured
    def initial_free_state(self, ev: Evaluation, start: int) -> np.ndarray:
        return self.Y0[start].copy()

    def free_state_slots_for(self, effects: list[Effect]) -> list[int]:
        return list(range(self.Y.shape[1]))

    @staticmethod
    def state_step(i: int) -> float:
        return 1e-6

    def simulate_from(self, effects: list[Effect], x0: np.ndarray, start: int) -> np.ndarray:
        return self._simulate(self.truth(list(effects)), x0, start)


def _regressors(family: ScaraFamily) -> dict[str, np.ndarray]:
    """Inverse-dynamics residual and the regressors of the SCARA's linear-in-parameter effects.

    Standard robot parameter identification: τ − τ_nom(q, q̇, q̈) = m_p ∂τ/∂m₃
    + Tᵢ sign(q̇ᵢ) + bᵢ q̇ᵢ, where the payload enters linearly (it adds to m₃ in
    A, B, C and the quill's weight, physics-notes §5), so ∂τ/∂m₃ is the
    difference of two inverse-dynamics evaluations.
    """
    if getattr(family, "_reg", None) is None:
        w = torque_residual(family)
        data = family.data
        q = data.Y[:, :3]
        p0, p1 = scara_params(family.rig), scara_params(family.rig, payload=1.0)
        dm = np.array([inverse_dynamics(q[i], w["qd"][i], w["qdd"][i], p1)
                       - inverse_dynamics(q[i], w["qd"][i], w["qdd"][i], p0) for i in range(data.n)])
        w["dm"] = dm
        family._reg = w
    return family._reg


def regression(family: ScaraFamily, ids: list[str]) -> dict[str, np.ndarray]:
    """Joint least-squares estimates of the named effects' vectors from the torque residual.

    Samples where a joint is (nearly) at rest are left out of that joint's
    equation: there static friction can take any value up to Tᵢ.
    """
    w = _regressors(family)
    r, v, dm = w["tau_res"], w["qd"], w["dm"]
    n = r.shape[0]
    cols, owners = [], []
    if "payload" in ids:
        cols.append(dm)
        owners.append(("payload", 0))
    for j in range(3):
        if "joint_coulomb_friction" in ids:
            c = np.zeros((n, 3))
            c[:, j] = np.sign(v[:, j])
            cols.append(c)
            owners.append(("joint_coulomb_friction", j))
        if "joint_viscous_friction" in ids:
            c = np.zeros((n, 3))
            c[:, j] = v[:, j]
            cols.append(c)
            owners.append(("joint_viscous_friction", j))
    if not cols:
        return {}
    scale = np.maximum(r.std(axis=0), 1e-9)
    moving = np.abs(v) > 0.02 * np.maximum(np.abs(v).max(axis=0), 1e-9)
    wgt = moving / scale  # (n, 3)
    X = np.stack([(c * wgt).ravel() for c in cols], axis=1)
    y = (r * wgt).ravel()
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    out: dict[str, np.ndarray] = {}
    for (eid, j), val in zip(owners, theta):
        size = 1 if eid == "payload" else 3
        out.setdefault(eid, np.zeros(size))[j] = max(float(val), 0.0)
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
