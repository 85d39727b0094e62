"""The flexible arm as seen by the analysis: a model family over one record.

A *model* is the rig plus a list of effects (the plant's truth description);
``ArmFamily.evaluate`` runs the plant kernel with a Kalman filter over the
record and returns the k-step prediction error. Model-structure choices that
are numerical, not physical — which mode basis, whether the consistent
second-order terms are kept — are the family's ``Nominal``; the discovery
picks the one that fits the record best before it looks for missing physics,
so that the truncation of an assumed-modes basis is never blamed on a
physical effect (physics-notes §1: the clamped-free basis with 2 modes puts
the second hub-free mode at 25.72 Hz, the pinned-hub basis at the exact
25.145 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from analysis.data import Data
from analysis.predictor import (
    Evaluation, arm_filter_predict, arm_free_run, arm_linear_system, kalman_gain, with_slot,
)
from plant.effects import Effect, apply_effects
from plant.effects.base import ArmTruth
from plant.effects.sensor_delay import delay_rows
from plant.flexarm import kernel as ak
from plant.flexarm.strain import strain_inverse
from plant.rig import FlexArmRig, ModelOptions

HORIZON_S = 0.2  # prediction window: ~2 periods of the first hub-free mode
BURN_S = 0.3     # filter start-up, not scored
INIT_S = 0.3     # span of the least-squares initial state


TERMS = {
    "consistent": "nonlinear (1.7)–(1.8) with foreshortening (consistent second order)",
    "softening": "nonlinear with centrifugal softening only (as the seed)",
    "linear": "linear (1.9)",
}


@dataclass(frozen=True)
class Nominal:
    """Numerical structure of the nominal model (not a physical effect).

    boundary : mode basis, "pinned-free" or "clamped-free"
    terms : "consistent", "softening" or "linear" (``TERMS``)
    """

    boundary: str = "pinned-free"
    terms: str = "consistent"

    def describe(self, modes: int) -> str:
        basis = ("pinned-hub (exact hub-free modes)" if self.boundary == "pinned-free"
                 else "clamped-free (hub-locked modes)")
        return f"{modes} {basis} modes, {TERMS[self.terms]}"

    def truth(self) -> ArmTruth:
        return ArmTruth(nonlinear=self.terms != "linear", foreshortening=self.terms == "consistent")


def least_squares_state(plant: ak.ArmPlant, linear: ak.ArmPlant, U: np.ndarray, Y: np.ndarray,
                        scale: np.ndarray, t0: float = 0.0) -> np.ndarray:
    """The augmented state at the first sample that best explains the first rows (MATLAB ``findstates``).

    A slow filter (one that must not hide model errors) cannot be left to
    recover from a poor start — a record may begin in motion, and one tach
    sample is noisy. With the linear part (A, B, C) of ``linear`` (the plant,
    or its engaged-mesh twin for a dead band), y(k) − offsets = C Aᵏ x₀ +
    (forced response), stacked over the rows and weighted by 1/``scale``,
    gives x₀; a little ridge towards the state read off the first sample keeps
    badly observable directions (a stiff rotor mode, a lag state) where they belong.
    The held slots are given: the command U[0] and, if a user term reads ``t``, the clock ``t0`` (s).
    """
    A, B, C, _ = arm_linear_system(linear)
    held = plant.held
    offsets = plant.params.offsets
    K = len(U)
    w = 1.0 / scale
    rows = np.empty((K, C.shape[0], A.shape[0]))
    forced = np.empty((K, C.shape[0]))
    Ak = np.eye(A.shape[0])
    xf = np.zeros(A.shape[0])
    for k in range(K):
        rows[k] = C @ Ak
        forced[k] = C @ xf
        Ak = A @ Ak
        xf = A @ xf + B * U[k]
    O = (rows * w[None, :, None]).reshape(-1, A.shape[0])
    rhs = ((Y - _pad(offsets, C.shape[0]) - forced) * w).ravel()
    y = Y[0]
    q = (strain_inverse(plant.model.C_eps).pinv @ (y[2:] - offsets)
         if plant.model.C_eps.shape[0] >= plant.model.n_modes else np.zeros(plant.model.n_modes))
    direct = np.delete(plant.initial_state(theta=y[0], theta_dot=y[1], q=q), held)
    lam = 1e-3 * np.linalg.norm(O, 2)
    x, *_ = np.linalg.lstsq(np.vstack([O, lam * np.eye(A.shape[0])]), np.concatenate([rhs, lam * direct]), rcond=None)
    for i in held:  # ascending: each insertion lands where the full layout has it
        x = np.insert(x, i, U[0] if i == int(plant.params.ip[ak.I_U]) else t0)
    return x


def _pad(offsets: np.ndarray, ny: int) -> np.ndarray:
    """Output offsets as a row over all outputs (θ and θ̇ have none)."""
    out = np.zeros(ny)
    out[ny - offsets.shape[0]:] = offsets
    return out[None, :]


def _q(v: float) -> float:
    """v rounded to 1/10 decade (0 stays 0): the grid of the gain cache."""
    return 0.0 if v <= 0 else float(10 ** (round(10 * np.log10(v)) / 10))


@lru_cache(maxsize=256)
def _plant(rig: FlexArmRig, truth: ArmTruth) -> ak.ArmPlant:
    return ak.build_arm_plant(rig, truth)


class ArmFamily:
    """Models of one flexible-arm record (see module docstring)."""

    kind = "flexible_arm"

    def __init__(self, rig: FlexArmRig, data: Data, nominal: Nominal = Nominal(),
                 horizon_s: float = HORIZON_S, burn_s: float = BURN_S):
        self.rig_file = rig
        self.nominal = nominal
        self.rig = replace(rig, model=ModelOptions(rig.model.modes, nominal.boundary))
        self.data = data
        self.horizon = max(10, int(round(horizon_s / data.h)))
        self.burn = min(int(round(burn_s / data.h)), data.n // 4)
        self.U = np.ascontiguousarray(data.U[:, 0])
        self.Y = np.ascontiguousarray(data.Y)
        # the filter's torque disturbance: a few % of the torque actually used
        self.sigma_tau = 0.05 * max(float(np.std(self.U)), 0.01 * rig.motor.peak_torque)
        scored = data.n - self.burn
        self.half = self.burn + scored // 2
        self._gains: dict = {}

    def with_nominal(self, nominal: Nominal) -> "ArmFamily":
        return ArmFamily(self.rig_file, self.data, nominal,
                         horizon_s=self.horizon * self.data.h, burn_s=self.burn * self.data.h)

    # ----------------------------------------------------------------- models
    def truth(self, effects: list[Effect]) -> ArmTruth:
        return apply_effects(self.rig, effects, self.nominal.truth())

    def plant(self, truth: ArmTruth) -> ak.ArmPlant:
        return _plant(self.rig, replace(truth, sensor_delay=0.0))

    def _inputs(self, truth: ArmTruth) -> np.ndarray:
        if truth.sensor_delay <= 0.0:
            return self.U
        # a pure delay of every measured channel is, for prediction, a delay of the input
        out = np.empty((self.U.shape[0], 1))
        delay_rows(self.U[:, None], truth.sensor_delay / self.data.h, out)
        return out[:, 0].copy()

    def initial_state(self, plant: ak.ArmPlant, U: np.ndarray) -> np.ndarray:
        """x̂(0) by least squares over the first ``INIT_S`` s (:func:`least_squares_state`)."""
        K = max(20, min(int(INIT_S / self.data.h), self.data.n // 4))
        return least_squares_state(plant, self._linear(plant), U[:K], self.Y[:K], self.data.scale,
                                   float(self.data.t[0]))

    def _linear(self, plant: ak.ArmPlant) -> ak.ArmPlant:
        """The plant whose linear part the filter and the initial state use.

        A dead band has no linear part (rotor and hub decouple, the hub becomes
        unobservable): linearise with the mesh engaged, a spring of the contact
        stiffness, which has the same state layout.
        """
        t = plant.truth
        if t.backlash > 0.0:
            return self.plant(replace(t, backlash=0.0, compliance=float(plant.params.fp[ak.F_KB])))
        return plant

    def gain(self, plant: ak.ArmPlant) -> np.ndarray:
        """Steady-state filter gain of the plant's linear part (cached on a coarse grid).

        The filter only supplies each window's starting state, so a gain from a
        nearby model is as good; parameters that do not touch the linear part
        (friction, offsets, delay, clip level, tilt) do not change it.
        """
        t = plant.truth
        key = replace(t, coulomb=0.0, gauge_offsets=(), sensor_delay=0.0, torque_limit=None,
                      tilt_angle=0.0, tilt_azimuth=0.0, backlash=1.0 if t.backlash > 0 else 0.0,
                      payload=_q(t.payload), viscous=_q(t.viscous), damping_ratio=_q(t.damping_ratio),
                      amp_time_constant=_q(t.amp_time_constant), compliance=_q(t.compliance))
        K = self._gains.get(key)
        if K is None:
            lin = self._linear(plant)
            A, _, C, G = arm_linear_system(lin)
            K = with_slot(kalman_gain(A, C, G, self.data.sigma, self.sigma_tau), lin.n_aug, lin.held)
            if K.shape[0] != plant.n_aug:  # backlash: same layout as the compliant drive
                raise AssertionError("gain layout mismatch")
            self._gains[key] = K
        return K

    def evaluate(self, effects: list[Effect] | ArmTruth) -> Evaluation:
        truth = effects if isinstance(effects, ArmTruth) else self.truth(effects)
        plant = self.plant(truth)
        U = self._inputs(truth)
        K = self.gain(plant)
        n, ny = self.Y.shape
        pred = np.empty((n, ny))
        innov = np.empty((n, ny))
        states = np.empty((n, plant.n_aug))
        pstates = np.empty((n, plant.n_aug))
        arm_filter_predict(plant.params, K, self.initial_state(plant, U), U, self.Y, self.horizon, self.burn,
                           pred, innov, states, pstates)
        r = (self.Y[self.burn:] - pred[self.burn:]) / self.data.scale
        return Evaluation.from_errors(r, self.half - self.burn, pred, innov, states, truth, pstates,
                                      self.Y[self.burn:], self.data.scale)

    def free_run(self, ev: Evaluation) -> np.ndarray:
        """Open-loop simulation from the filtered state at the end of the burn-in (drifts: shown, not scored)."""
        plant = self.plant(ev.truth)
        U = self._inputs(ev.truth)
        out = np.array(ev.pred, copy=True)
        arm_free_run(plant.params, ev.states[self.burn].copy(), U, self.burn, out)
        return out

    def whiteness_residual(self, ev: Evaluation, start: int) -> np.ndarray:
        """(m, n_y) what the residual tests judge: the filter's one-step innovations from ``start``."""
        return ev.innov[start:]

    def filter_time_constant(self, ev: Evaluation) -> float | None:
        """τ = −h/ln ρ of the filter's slowest error pole ρ of x̃⁺ = (I − K C) A x̃ (s), None if ρ ≥ 1."""
        plant = self.plant(ev.truth)
        lin = self._linear(plant)
        A, _, C, _ = arm_linear_system(lin)
        K = np.delete(self.gain(plant), lin.held, axis=0)
        rho = float(np.max(np.abs(np.linalg.eigvals((np.eye(A.shape[0]) - K @ C) @ A))))
        return float(-self.data.h / np.log(rho)) if 0.0 < rho < 1.0 else None

    # ----------------------------------------------------------------- free run from a chosen state
    def initial_free_state(self, ev: Evaluation, start: int) -> np.ndarray:
        """The filtered state at sample ``start``: where the verdict's free run begins."""
        return np.array(ev.states[start], copy=True)

    def free_state_slots_for(self, effects: list[Effect]) -> list[int]:
        """Indices of the state the free run's initial condition may be corrected in (not the command, the clock)."""
        plant = self.plant(self.truth(list(effects)))
        return [i for i in range(plant.n_aug) if i not in plant.held]

    @staticmethod
    def state_step(i: int) -> float:
        """Finite-difference step of state component ``i`` (rad, rad/s, modal m: all small)."""
        return 1e-6

    def simulate_from(self, effects: list[Effect], x0: np.ndarray, start: int) -> np.ndarray:
        """(n, n_y) open-loop outputs from ``x0`` at sample ``start`` with these effects (rows before: 0)."""
        truth = self.truth(list(effects))
        plant = self.plant(truth)
        out = np.zeros_like(self.Y)
        arm_free_run(plant.params, np.asarray(x0, float), self._inputs(truth), start, out)
        return out

