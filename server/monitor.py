"""The live model monitor: is the nominal model missing something, right now?

A tick consumer per experiment. It runs the rig's nominal model as a
steady-state Kalman filter on the measured torque and outputs (the very plant
kernel the analysis uses) and judges the innovation e = y − Cx̂(k|k−1) on a
sliding window of ``WINDOW_S`` with the analysis verdict's rule and noise model
(``analysis.verdict.stretch_check``), so the banner and the analysis cannot
disagree on what "within the noise" means:

* noise model: each channel's error scale s_c (``analysis.data.error_scale``:
  its noise σ_c, estimated from the first seconds and never below the rig's
  quantisation, or 0.1 % of the channel's spread so far). Noise alone gives an
  innovation of RMS √S_cc (S the filter's innovation covariance): the band;
* a window is *in excess* where the verdict would see a failure window (the
  moving RMS of e/s over the analysis's horizon ``HORIZON_S`` above
  ``FAIL_RATIO`` × the band) or a residual that is not white (more than 5 % of
  its autocorrelations outside the 99 % band **and** an AR-predictable part
  above ``PATTERN_MARGIN`` s_c).

The flag has hysteresis (:func:`update_flag`, a pure function): it is raised
after ``Hysteresis.raise_after`` windows in a row in excess, and cleared only
after ``clear_after`` windows in a row clearly inside (below the lower
thresholds ``clear_ratio``/``clear_pattern``: the margin): a run on the edge
neither flickers nor says "all well" while most windows exceed. Then the page
says so plainly and offers to analyse the run so far. The SCARA, whose state is
measured, is checked on its one-step prediction error instead of a filter's
innovation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from analysis.arm import HORIZON_S
from analysis.data import error_scale
from analysis.verdict import BAND_FRACTION, FAIL_RATIO, PATTERN_MARGIN, stretch_check

log = logging.getLogger(__name__)

WINDOW_S = 2.0
STEP_S = 0.5
WARMUP_S = 2.0      # noise estimate, then the filter settles
CONSECUTIVE = 3     # windows in a row in excess before the flag is raised


@dataclass(frozen=True)
class Hysteresis:
    """Thresholds of the monitor's flag (windows of ``WINDOW_S`` every ``STEP_S``).

    A window is *in excess* when ``ratio > raise_ratio`` or ``pattern > raise_pattern`` (the verdict's
    failure window and its "not white"), *clear* when ``ratio < clear_ratio`` and ``pattern <
    clear_pattern`` (the margin), else neither. ratio: the largest moving RMS of the window's errors
    over the horizon, in noise bands (≈ 1 for a right model); pattern: the largest AR-predictable part
    over s_c among the channels whose autocorrelation fails the band test (0 when none does).
    """

    raise_ratio: float = FAIL_RATIO
    clear_ratio: float = 2.0
    raise_pattern: float = PATTERN_MARGIN
    clear_pattern: float = 0.35
    raise_after: int = CONSECUTIVE     # 1.5 s of sustained excess
    clear_after: int = 6               # 3 s clearly within the noise

    def __post_init__(self) -> None:
        if not (0 < self.clear_ratio <= self.raise_ratio):
            raise ValueError(f"clear_ratio = {self.clear_ratio}: must be in (0, raise_ratio = {self.raise_ratio}]")
        if not (0 < self.clear_pattern <= self.raise_pattern):
            raise ValueError(f"clear_pattern = {self.clear_pattern}: must be in (0, raise_pattern = {self.raise_pattern}]")
        if self.raise_after < 1 or self.clear_after < 1:
            raise ValueError(f"raise_after = {self.raise_after}, clear_after = {self.clear_after}: must be ≥ 1")


@dataclass(frozen=True)
class FlagState:
    """The flag and its two streaks (windows in a row in excess / clear)."""

    flagged: bool = False
    excess: int = 0
    clear: int = 0


def update_flag(state: FlagState, ratio: float, pattern: float, h: Hysteresis = Hysteresis()) -> FlagState:
    """The flag after one more window (pure): raised after ``h.raise_after`` windows in excess in a row,
    cleared after ``h.clear_after`` clear windows in a row; a window in between (above the clear margin,
    not in excess) breaks both streaks and keeps the flag as it is (``Hysteresis``)."""
    excess = ratio > h.raise_ratio or pattern > h.raise_pattern
    clear = ratio < h.clear_ratio and pattern < h.clear_pattern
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
        self.buf = np.zeros((W, ny))     # innovations (SI), ring
        self._moments = np.zeros((3, ny))  # rows, Σy, Σy²: each channel's spread so far (the error scale)
        self.noise_pattern = np.zeros(ny)  # the pattern noise alone leaves (over s_c): none for a filter's innovations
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
        self._count_moments(Y)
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
            self.params = sk.pack_params(self.rig)
            self.nsub = sk.default_substeps(self.rig, self.h)
            self._xn = np.zeros(6)
            # one-step prediction error of a measured state, e(k) = n(k) − F n(k−1) + model error: the noise
            # of y(k) and that of y(k−1) through the step's Jacobian F (a quill position predicted from a
            # noisy rate carries h × its noise). Noise alone leaves a pattern of its own (a differenced
            # noise is predictable in part): the verdict's margin applies to what comes on top of it.
            F = self._scara_jacobian(Y[-1], U[-1], sigma)
            R = np.diag(sigma**2)
            S = R + F @ R @ F.T
            n = np.random.default_rng(0).standard_normal((self.W + 1, len(sigma))) * sigma
            e0 = n[1:] - n[:-1] @ F.T
            sc = error_scale(sigma, Y.std(axis=0))
            self.noise_pattern = stretch_check(e0 / sc, np.sqrt(np.diag(S)) / sc, HORIZON_S, self.h)["pattern_ratio"]
        self.set_noise(sigma, np.sqrt(np.diag(S)))

    def set_noise(self, sigma: np.ndarray, innovation_std: np.ndarray) -> None:
        """The noise model (n_y,), SI: each channel's sensor noise σ_c and the RMS of its innovation under
        noise alone (the band); the checks start."""
        self.sigma = np.asarray(sigma, float)
        self.innovation_std = np.asarray(innovation_std, float)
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
        self._count_moments(Y)
        self._push(innov)
        self.count += len(rows)

    def _count_moments(self, Y: np.ndarray) -> None:
        self._moments += [np.full(Y.shape[1], float(len(Y))), Y.sum(axis=0), (Y * Y).sum(axis=0)]

    def scale(self) -> np.ndarray:
        """The error scale s_c now (``analysis.data.error_scale`` over the rows seen so far)."""
        n, s1, s2 = self._moments
        n = np.maximum(n, 1.0)
        spread = np.sqrt(np.maximum(s2 / n - (s1 / n) ** 2, 0.0))
        return error_scale(self.sigma, spread)

    def _scara_jacobian(self, y: np.ndarray, u: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """∂(one step)/∂y at the measured state y (6,), by central differences of σ-sized steps."""
        from plant.scara import kernel as sk

        F = np.zeros((6, 6))
        a, b = np.zeros(6), np.zeros(6)
        for j in range(6):
            d = np.zeros(6)
            d[j] = max(sigma[j], 1e-9)
            sk.step(self.params, y + d, u, self.h, self.nsub, a)
            sk.step(self.params, y - d, u, self.h, self.nsub, b)
            F[:, j] = (a - b) / (2 * d[j])
        return F

    def _scara_innov(self, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
        from plant.scara import kernel as sk

        out = np.zeros_like(Y)
        for i in range(len(Y)):
            if self._prev_y is not None:
                sk.step(self.params, self._prev_y, self._prev_u, self.h, self.nsub, self._xn)
                out[i] = Y[i] - self._xn
            self._prev_y, self._prev_u = Y[i].copy(), U[i].copy()
        return out

    def _push(self, e: np.ndarray) -> None:
        """Innovations (n, n_y), SI, into the window; a check every ``STEP_S`` once it is half full."""
        for row in e:
            self.buf[self.pos] = row
            self.pos = (self.pos + 1) % self.W
            self.filled = min(self.filled + 1, self.W)
            self.since += 1
            if self.since >= self.step and self.filled >= self.W // 2:
                self.since = 0
                self._check()

    def _check(self) -> None:
        n = self.filled
        idx = (self.pos - n + np.arange(n)) % self.W
        scale = self.scale()
        st = stretch_check(self.buf[idx] / scale, self.innovation_std / scale, HORIZON_S, self.h)
        peak = st["peak_ratio"]
        # a pattern counts where the band test fails, as in the verdict's "white"; the part noise alone
        # leaves (``noise_pattern``) adds in quadrature and is taken off
        beyond = np.sqrt(np.maximum(st["pattern_ratio"] ** 2 - self.noise_pattern ** 2, 0.0))
        pattern = np.where(st["autocorr_outside_band"] > BAND_FRACTION, beyond, 0.0)
        ratio, pat = float(peak.max()), float(pattern.max())
        bad = ratio > FAIL_RATIO or pat > PATTERN_MARGIN
        self.checked += 1
        self.flagged += int(bad)          # windows in excess, flag or not
        self.flag = update_flag(self.flag, ratio, pat)
        self.streak = self.flag.excess
        self.was_flagged = self.was_flagged or self.flag.flagged
        order = np.argsort(-np.maximum(peak / FAIL_RATIO, pattern / PATTERN_MARGIN))
        self.last = {"peak_ratio": round(ratio, 3), "pattern_ratio": round(pat, 3),
                     "channels": {c: {"peak_ratio": round(float(p), 3), "pattern_ratio": round(float(q), 3),
                                      "autocorr_outside_band": round(float(a), 3), "white": bool(w)}
                                  for c, p, q, a, w in zip(self.names, peak, beyond,
                                                           st["autocorr_outside_band"], st["white"])},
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
            "watching": ("The nominal model explains the measurements: its one-step errors stay within the noise band "
                     "and look like sensor noise (the analysis's rule on short windows)."),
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
            msg = (f"The model is missing something: over the last {WINDOW_S:g} s the model's one-step errors reach "
                   f"{last['peak_ratio']:.1f}× what sensor noise explains (the analysis calls more than {FAIL_RATIO:g}× "
                   f"a failure window)"
                   + (f" and have a pattern in time {last['pattern_ratio']:.1f}× the noise (the analysis calls more than "
                      f"{PATTERN_MARGIN:g}× not white)" if last["pattern_ratio"] > PATTERN_MARGIN else "")
                   + f"; worst in {', '.join(last['worst'])}. Analyse the run so far to find out what.")
        return {"state": self.state, "message": msg, "windows_checked": self.checked,
                "windows_flagged": self.flagged, "consecutive": self.streak, "window_s": WINDOW_S,
                "flag": {"flagged": self.flag.flagged, "excess_streak": self.flag.excess,
                         "clear_streak": self.flag.clear, "was_flagged": self.was_flagged},
                "noise_std": dict(zip(self.names, map(float, getattr(self, "sigma", np.zeros(len(self.names)))))),
                "rule": {"horizon_s": HORIZON_S, "fail_ratio": FAIL_RATIO, "pattern_margin": PATTERN_MARGIN,
                         "clear_ratio": Hysteresis().clear_ratio, "clear_pattern": Hysteresis().clear_pattern},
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


