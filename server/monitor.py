"""The live model monitor: is the nominal model missing something, right now?

A tick consumer per experiment. It runs the rig's nominal model as a
steady-state Kalman filter on the measured torque and outputs (the very plant
kernel the analysis uses) and checks the innovation y − Cx̂(k|k−1) on a
sliding window:

* normalised innovation squared (NIS): eᵀS⁻¹e, S the innovations' covariance
  of the filter; its mean is n_y when the model and the noise are right;
* whiteness: the autocorrelation of the whitened innovations at lags
  1…``LAGS`` against the 99 % band ±2.58/√W of a white sequence.

The sensor noise is estimated from the first seconds of the run (other rigs
have other sensors), never below the rig's quantisation. The flag has
hysteresis (:func:`update_flag`, a pure function): it is raised after
``Hysteresis.raise_after`` windows in a row in excess (mean NIS above
``NIS_RATIO`` n_y, or more than ``WHITE_FRACTION`` of the autocorrelations
outside the band), and cleared only after ``clear_after`` windows in a row
clearly inside (below the lower thresholds ``clear_ratio``/``clear_white``): a
run on the edge neither flickers nor says "all well" while most windows
exceed. Then the page says so plainly and offers to analyse the run so far. The SCARA, whose state is measured, is checked on its one-step
prediction error instead of a filter's innovation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

WINDOW_S = 2.0
STEP_S = 0.5
WARMUP_S = 2.0      # noise estimate, then the filter settles
LAGS = 20
NIS_RATIO = 3.0     # mean NIS above 3 n_y: innovations far larger than the noise explains
WHITE_FRACTION = 0.25
CONSECUTIVE = 3     # windows in a row in excess before the flag is raised


@dataclass(frozen=True)
class Hysteresis:
    """Thresholds of the monitor's flag (windows of ``WINDOW_S`` every ``STEP_S``).

    A window is *in excess* when ``nis_ratio > raise_ratio`` or ``white > raise_white``,
    *clear* when ``nis_ratio < clear_ratio`` and ``white < clear_white`` (the margin), else
    neither. nis_ratio: mean normalised innovation squared over n_y (1 for a right model);
    white: fraction of the autocorrelations at lags 1…LAGS outside the 99 % band (≈ 0.01).
    """

    raise_ratio: float = NIS_RATIO
    clear_ratio: float = 2.0
    raise_white: float = WHITE_FRACTION
    clear_white: float = 0.15
    raise_after: int = CONSECUTIVE     # 1.5 s of sustained excess
    clear_after: int = 6               # 3 s clearly within the noise

    def __post_init__(self) -> None:
        if not (0 < self.clear_ratio <= self.raise_ratio):
            raise ValueError(f"clear_ratio = {self.clear_ratio}: must be in (0, raise_ratio = {self.raise_ratio}]")
        if not (0 < self.clear_white <= self.raise_white):
            raise ValueError(f"clear_white = {self.clear_white}: must be in (0, raise_white = {self.raise_white}]")
        if self.raise_after < 1 or self.clear_after < 1:
            raise ValueError(f"raise_after = {self.raise_after}, clear_after = {self.clear_after}: must be ≥ 1")


@dataclass(frozen=True)
class FlagState:
    """The flag and its two streaks (windows in a row in excess / clear)."""

    flagged: bool = False
    excess: int = 0
    clear: int = 0


def update_flag(state: FlagState, nis_ratio: float, white: float, h: Hysteresis = Hysteresis()) -> FlagState:
    """The flag after one more window (pure): raised after ``h.raise_after`` windows in excess in a row,
    cleared after ``h.clear_after`` clear windows in a row; a window in between (above the clear margin,
    not in excess) breaks both streaks and keeps the flag as it is."""
    excess = nis_ratio > h.raise_ratio or white > h.raise_white
    clear = nis_ratio < h.clear_ratio and white < h.clear_white
    st = replace(state, excess=state.excess + 1 if excess else 0, clear=state.clear + 1 if clear else 0)
    if not st.flagged and st.excess >= h.raise_after:
        return replace(st, flagged=True)
    if st.flagged and st.clear >= h.clear_after:
        return replace(st, flagged=False)
    return st


class ModelMonitor:
    # fed on its own thread (server.experiments.RingDrain): the first _setup (filter design, kernels)
    # takes seconds and the per-batch filter is CPU work, neither belongs on the event loop
    threaded = True
    drain_interval_s = 0.1

    def __init__(self, exp: Any):
        from drivers import telemetry

        self.exp = exp
        self.rig = exp.rig
        self.h = 1.0 / self.rig.sampling.rate
        idx = telemetry.index(self.rig.kind)
        if self.rig.kind == "flexible_arm":
            self.u_cols = [idx["torque"]]
            self.y_cols = [idx["theta"], idx["theta_dot"]] + [idx[f"eps{k + 1}"] for k in range(len(self.rig.gauges.positions))]
            self.names = ["theta", "theta_dot"] + [f"eps{k + 1}" for k in range(len(self.rig.gauges.positions))]
        else:
            self.u_cols = [idx["tau1"], idx["tau2"], idx["f3"]]
            self.names = ["theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot"]
            self.y_cols = [idx[c] for c in self.names]
        W = int(WINDOW_S / self.h)
        self.W, self.step = W, int(STEP_S / self.h)
        self.warm = int(WARMUP_S / self.h)
        ny = len(self.y_cols)
        self.buf = np.zeros((W, ny))     # whitened innovations, ring
        self.nis = np.zeros(W)
        self.count = 0                   # rows seen
        self.filled = 0                  # rows in the ring
        self.pos = 0
        self.since = 0
        self.warm_rows: list[np.ndarray] = []
        self.ready = False
        self.checked = self.flagged = self.streak = 0
        self.flag = FlagState()
        self.was_flagged = False          # the flag was up at some time during the run
        self.state = "warming up"
        self.last: dict[str, Any] = {}
        self._prev_y = None

    # ------------------------------------------------------------------ set-up
    def _setup(self, rows: np.ndarray) -> None:
        from analysis.data import noise_std

        U = rows[:, self.u_cols]
        Y = rows[:, self.y_cols]
        sigma = np.array([noise_std(Y[:, j]) for j in range(Y.shape[1])])
        if self.rig.kind == "flexible_arm":
            from analysis.predictor import arm_linear_system, innovation_covariance, kalman_gain, with_slot
            from plant.flexarm import kernel as ak

            s = self.rig.sensors
            sigma[0] = max(sigma[0], s.encoder_step / np.sqrt(12.0))
            sigma = np.maximum(sigma, 1e-12)
            plant = ak.build_arm_plant(self.rig)
            A, _, C, G = arm_linear_system(plant)
            sig_tau = 0.01 * self.rig.motor.peak_torque
            self.K = with_slot(kalman_gain(A, C, G, sigma, sig_tau), plant.n_aug, plant.held)
            S = innovation_covariance(A, C, G, sigma, sig_tau)
            from analysis.arm import least_squares_state
            from analysis.predictor import arm_filter_block

            self.plant = plant
            scale = np.maximum(sigma, 1e-3 * np.maximum(Y.std(axis=0), 1e-12))
            k = min(len(U), int(0.3 / self.h))
            self.x = least_squares_state(plant, plant, U[:k, 0], Y[:k], scale)
            self.wk = plant.workspace()
            self.yh = np.zeros(Y.shape[1])
            # filter through the warm-up rows so the live part starts converged
            arm_filter_block(plant.params, self.K, self.x, self.wk, self.yh, np.ascontiguousarray(U[:, 0]),
                             np.ascontiguousarray(Y), np.empty_like(Y))
        else:
            from plant.scara import kernel as sk

            self._prev_y, self._prev_u = Y[-1].copy(), U[-1].copy()
            s = self.rig.sensors
            q = np.array([2 * np.pi / s.encoder_counts] * 2 + [s.d3_resolution]) / np.sqrt(12.0)
            sigma[:3] = np.maximum(sigma[:3], q)
            sigma = np.maximum(sigma, 1e-12)
            # one-step prediction error of a measured state: the noise of y(k) and of y(k−1) propagated
            S = np.diag(2.0 * sigma**2)
            self.params = sk.pack_params(self.rig)
            self.nsub = sk.default_substeps(self.rig, self.h)
            self._xn = np.zeros(6)
        self.sigma = sigma
        self.Linv = np.linalg.inv(np.linalg.cholesky(S))
        self.ready = True
        self.state = "watching"

    # ------------------------------------------------------------------ consumer
    def on_rows(self, rows: np.ndarray, first_seq: int, dropped: int) -> None:
        if not len(rows):
            return
        if not self.ready:
            self.warm_rows.append(np.array(rows, copy=True))
            self.count += len(rows)
            if self.count >= self.warm:
                self._setup(np.concatenate(self.warm_rows))
                self.warm_rows = []
            return
        U = np.ascontiguousarray(rows[:, self.u_cols])
        Y = np.ascontiguousarray(rows[:, self.y_cols])
        if self.rig.kind == "flexible_arm":
            from analysis.predictor import arm_filter_block

            innov = np.empty_like(Y)
            arm_filter_block(self.plant.params, self.K, self.x, self.wk, self.yh, U[:, 0].copy(), Y, innov)
        else:
            innov = self._scara_innov(U, Y)
        if dropped:   # rows were lost: the filter keeps going, the statistics start again
            self.filled = 0
        z = innov @ self.Linv.T
        self._push(z)
        self.count += len(rows)

    def _scara_innov(self, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
        from plant.scara import kernel as sk

        out = np.zeros_like(Y)
        for i in range(len(Y)):
            if self._prev_y is not None:
                sk.step(self.params, self._prev_y, self._prev_u, self.h, self.nsub, self._xn)
                out[i] = Y[i] - self._xn
            self._prev_y, self._prev_u = Y[i].copy(), U[i].copy()
        return out

    def _push(self, z: np.ndarray) -> None:
        for row in z:
            self.buf[self.pos] = row
            self.nis[self.pos] = row @ row
            self.pos = (self.pos + 1) % self.W
            self.filled = min(self.filled + 1, self.W)
            self.since += 1
            if self.since >= self.step and self.filled >= self.W // 2:
                self.since = 0
                self._check()

    def _check(self) -> None:
        n = self.filled
        idx = (self.pos - n + np.arange(n)) % self.W
        z = self.buf[idx]
        ny = z.shape[1]
        ratio = float(self.nis[idx].mean() / ny)
        bound = 2.576 / np.sqrt(n)
        zc = z - z.mean(axis=0)
        var = np.maximum((zc**2).sum(axis=0), 1e-300)
        outside = []
        worst = np.zeros(ny)
        for lag in range(1, LAGS + 1):
            r = (zc[lag:] * zc[:-lag]).sum(axis=0) / var
            outside.append(np.abs(r) > bound)
            worst = np.maximum(worst, np.abs(r))
        frac = float(np.mean(outside))
        per = (z**2).mean(axis=0)
        bad = ratio > NIS_RATIO or frac > WHITE_FRACTION
        self.checked += 1
        self.flagged += int(bad)          # windows in excess, flag or not
        self.flag = update_flag(self.flag, ratio, frac)
        self.streak = self.flag.excess
        self.was_flagged = self.was_flagged or self.flag.flagged
        order = np.argsort(-per)
        self.last = {"nis_ratio": round(ratio, 3), "autocorr_outside_band": round(frac, 3),
                     "channels": {c: {"power_ratio": round(float(p), 3), "max_autocorr": round(float(w), 3)}
                                  for c, p, w in zip(self.names, per, worst)},
                     "worst": [self.names[i] for i in order[:2]]}
        self.state = "missing-physics" if self.flag.flagged else "watching"

    def on_event(self, t: float | None, kind: str, payload: Any) -> None:
        pass

    def on_end(self, reason: str, detail: str) -> None:
        if not self.flag.flagged:
            self.state = "ended"

    # ------------------------------------------------------------------ view
    def view(self) -> dict[str, Any]:
        msg = {
            "warming up": "Learning the sensor noise; the check starts after the first seconds.",
            "watching": "The nominal model explains the measurements: innovations look like sensor noise.",
            "ended": ("The run has ended; the nominal model's one-step errors stayed within the noise (a live "
                      "check of short windows: the analysis of the run also judges its free run and residual "
                      "patterns, and slow effects show only there)."),
        }.get(self.state)
        share = self.flagged / self.checked if self.checked else 0.0
        if self.state == "watching" and (self.was_flagged or share > 0.25):
            msg = (f"Within the noise now, but {self.flagged} of {self.checked} windows so far exceeded it"
                   + (" and the model was flagged earlier in the run" if self.was_flagged else "")
                   + ": the model may be missing something; analyse the run so far to find out.")
        elif self.state == "ended" and (self.was_flagged or share > 0.25):
            msg = (f"The run has ended; {self.flagged} of {self.checked} windows exceeded the noise"
                   + (" and the model was flagged during the run" if self.was_flagged else "")
                   + ": analyse it to find out what the model misses.")
        if self.state == "missing-physics":
            last = self.last
            msg = (f"The model is missing something: over the last {WINDOW_S:g} s the model's one-step errors are "
                   f"{np.sqrt(last['nis_ratio']):.1f}× what sensor noise explains"
                   + (f" and correlated in time ({100 * last['autocorr_outside_band']:.0f} % of the autocorrelations "
                      "outside the 99 % band)" if last["autocorr_outside_band"] > WHITE_FRACTION else "")
                   + f"; worst in {', '.join(last['worst'])}. Analyse the run so far to find out what.")
        return {"state": self.state, "message": msg, "windows_checked": self.checked,
                "windows_flagged": self.flagged, "consecutive": self.streak, "window_s": WINDOW_S,
                "flag": {"flagged": self.flag.flagged, "excess_streak": self.flag.excess,
                         "clear_streak": self.flag.clear, "was_flagged": self.was_flagged},
                "noise_std": dict(zip(self.names, map(float, getattr(self, "sigma", np.zeros(len(self.names)))))),
                "last": self.last, "session_id": getattr(self.exp, "session_id", None)}


def warm() -> None:
    """Load the monitor's compiled kernels (numba cache) and design code once, at start-up in a worker
    thread, so the first run's set-up does not pay for them. Best effort."""
    from types import SimpleNamespace

    from drivers import telemetry
    from plant.rig import builtin_rig_names, load_rig

    for name in builtin_rig_names():
        try:
            rig = load_rig(name)
            mon = ModelMonitor(SimpleNamespace(rig=rig, session_id=None))
            rows = np.random.default_rng(0).normal(0.0, 1e-3, (mon.warm + mon.step, len(telemetry.names(rig.kind))))
            mon.on_rows(rows[:mon.warm], 0, 0)
            mon.on_rows(rows[mon.warm:], mon.warm, 0)
        except Exception:   # a rig the monitor cannot model: its run will say so
            log.debug("monitor warm-up on %s failed", name, exc_info=True)


def monitor_factory(exp: Any) -> ModelMonitor:
    """Consumer factory for ``ExperimentManager.consumer_factories``."""
    exp.monitor = ModelMonitor(exp)
    return exp.monitor


