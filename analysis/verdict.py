"""One verdict over a record: explained or not, where the model fails, what its residuals show.

Every panel of the analysis (``to_json``, the CLI, the dashboard's switches) reads
this one judgement, so they cannot contradict each other. All of it uses one
noise model, the analysis's error scale s_c of each channel c (``Data.scale``:
the channel's noise σ_c, or 0.1 % of its spread where the noise is smaller —
errors below that are irrelevant), and one start, the end of the filter's
start-up transient.

* **Start-up** (:func:`startup`). The k-step windows start from the Kalman
  filter's state, and the filter is deliberately slow (it must not hide model
  errors): it needs a few of its own time constants to forget the
  least-squares initial state. The slowest pole ρ of the filter's error
  dynamics x̃⁺ = (I − K C) A x̃ gives τ = −h/ln ρ; nothing before
  ``burn + SETTLE_TAUS`` τ (at most ``SETTLE_MAX_S``, at most a quarter of the
  record) is judged, and the JSON says so.
* **Prediction** (k-step, MATLAB ``compare(data, sys, k)``): the mean cost
  within ``EXPLAINED_MARGIN`` × the noise floor and no channel above
  ``CHANNEL_EXPLAINED`` × its floor (spec §3.1, unchanged), and no *failure
  window*: the moving RMS of (y − ŷ)/s over the horizon above ``FAIL_RATIO``
  (``analysis.residuals``) after the start-up.
* **Free run** (:func:`free_run_check`): the model simulated open loop from the
  end of the start-up, driven by the measured input. A hub that is a free
  double integrator drifts from any error in the initial state, and a fitted
  parameter drifts it within its uncertainty; neither is a missing effect. So,
  as MATLAB's ``compare(data, sys, Inf)`` estimates the initial condition, the
  free-run error is taken after a linearised least-squares correction of the
  initial state (free) and of each fitted parameter of the verdict (bounded to
  ± ``PARAM_SIGMAS`` of its standard deviation from the k-step fit, or 1 % of
  its value if wider: ``PARAM_REL_FLOOR``). What is
  left, judged with the same failure windows, is what the model's structure
  cannot follow: a slow effect (viscous friction on a heavy arm) that a 0.2 s
  prediction hides shows here.
* **Residuals** (:func:`residual_summary`): MATLAB ``resid``'s band tests on the
  one-step innovations (the SCARA, which has no filter: its k-step errors with
  each window's offset and slope removed, ``ScaraFamily.whiteness_residual``;
  autocorrelation, cross-correlation with the input) say
  whether a pattern is *detectable*; the verdict asks whether it *matters* on
  the same scale as the rest. A channel is ``white`` unless more than 5 % of its
  autocorrelations leave the 99 % band **and** the part of the innovation a
  linear predictor (AR(``AR_ORDER``)) forecasts has an RMS above
  ``PATTERN_MARGIN`` × s_c; ``independent_of_input`` likewise, with the part a
  FIR of the past input (lags 1…``FIR_LAGS``) explains. A steady-state filter
  tuned with a fictitious torque disturbance is not optimal for the record, so
  even the exact model's innovations are slightly coloured — by a few % of the
  noise, far below what any effect of the library leaves.

``explained`` is the conjunction: prediction, no failure window, free run,
and every channel white and independent of the input. When the free run
fails, the library's smooth one-parameter effects are tried on it
(``free_run.suspects``); ``analysis.api`` follows the best one
(``discover.adopt``). :func:`unexplained` puts the judgement in words (spec §3.1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from analysis.discover import CHANNEL_MARGIN, NEGLIGIBLE, NOISE_MARGIN
from analysis.residuals import CONFIDENCE_Z, FAIL_RATIO, band_ratio, correlations, failure_windows
from plant.effects import Effect

EXPLAINED_MARGIN = NOISE_MARGIN * 1.5  # the whole k-step error: at most this × the noise floor …
CHANNEL_EXPLAINED = CHANNEL_MARGIN     # … and no channel above this × its own floor
BAND_FRACTION = 0.05           # resid's rule: at most 5 % of the correlations outside the 99 % band
PATTERN_MARGIN = 0.5           # a detectable pattern matters when its RMS exceeds half the noise scale
AR_ORDER = 20
FIR_LAGS = 50
SETTLE_TAUS = 3.0
MAX_LAG = 50                   # the band test's lags (``analysis.residuals.correlations``)
__all__ = ["FAIL_RATIO", "Verdict", "judge", "kstep_failures", "residual_summary", "free_run_check",
           "startup", "prediction_within_noise", "stretch_check", "unexplained"]
SETTLE_MAX_S = 1.5
PARAM_SIGMAS = 3.0
PARAM_REL_FLOOR = 0.01  # … or 1 % of the value, whichever is wider (the k-step σ is optimistic: see free_run_check)


# --------------------------------------------------------------------------- start-up
def startup(family, ev) -> dict:
    """The start-up transient excluded from the judgement: {"from_s", "to_s", "index", "reason"}.

    Arm: the filter's slowest error pole (module docstring). SCARA: windows
    start from the measured state, so only the burn-in.
    """
    d = family.data
    burn = family.burn
    tau_s = family.filter_time_constant(ev)
    settle = burn
    if tau_s is not None:
        settle = burn + int(round(min(SETTLE_TAUS * tau_s, SETTLE_MAX_S) / d.h))
    settle = int(min(settle, max(burn, d.n // 4)))
    if tau_s is None:
        reason = (f"the first {burn * d.h:g} s start the model from the measured state and are not judged")
    else:
        reason = (f"the Kalman filter forgets its least-squares start with time constant {tau_s:.3g} s (its "
                  f"slowest error pole); the first {settle * d.h:.3g} s (burn-in {burn * d.h:g} s + "
                  f"{SETTLE_TAUS:g} τ, at most {SETTLE_MAX_S:g} s) are its start-up, not the model's error, "
                  "and are not judged")
    return {"from_s": float(d.t[0]), "to_s": float(d.t[min(settle, d.n - 1)]), "index": settle,
            "time_constant_s": None if tau_s is None else round(float(tau_s), 4), "reason": reason}


# --------------------------------------------------------------------------- k-step windows
def kstep_failures(family, ev, start: int) -> list[dict]:
    """Failure windows of the k-step prediction after ``start``, on the noise scale."""
    d = family.data
    s = slice(start, None)
    err = (d.Y[s] - ev.pred[s]) / d.scale
    return failure_windows(d.t[s], err, np.ones(len(d.outputs)), d.outputs, family.horizon * d.h, d.h)


# --------------------------------------------------------------------------- residuals
def _ar_pattern(e: np.ndarray, p: int = AR_ORDER) -> float:
    """RMS of the part of ``e`` an AR(p) least-squares one-step predictor forecasts."""
    n = e.size
    if n <= 4 * p:
        return 0.0
    x = e - e.mean()
    X = np.column_stack([x[p - k - 1:n - k - 1] for k in range(p)])
    return float(_explained_rms(X, x[p:, None])[0])


def _explained_rms(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """RMS per column of Y of its least-squares projection on the columns of X (normal equations:
    the toggle re-judges every model, and an SVD of a 20 s record's regressors costs ~0.1 s)."""
    G = X.T @ X
    G[np.diag_indices_from(G)] += 1e-12 * np.trace(G) / G.shape[0] + 1e-300
    b = X.T @ Y
    coef = np.linalg.solve(G, b)
    return np.sqrt(np.maximum((coef * b).sum(axis=0), 0.0) / Y.shape[0])


def _fir_pattern(E: np.ndarray, u: np.ndarray, lags: int = FIR_LAGS) -> np.ndarray:
    """RMS per column of E of the part a FIR of the past inputs u (n, n_u), lags 1…``lags``, explains.

    Lag 0 is left out: in closed loop the command of sample k is computed from the
    measurement of sample k, so it carries that sample's noise (feedback, not a model error).
    """
    n = E.shape[0]
    if n <= 4 * lags:
        return np.zeros(E.shape[1])
    uc = u - u.mean(axis=0)
    cols = [uc[lags - k:n - k, i] for i in range(u.shape[1]) for k in range(1, lags + 1)]
    return _explained_rms(np.column_stack(cols), E[lags:] - E[lags:].mean(axis=0))


def residual_summary(family, ev, start: int, corr: dict | None = None) -> dict:
    """Per channel: the band tests of ``resid`` and the verdict's ``white``/``independent_of_input``.

    Keys per channel: ``autocorr_outside_band``, ``crosscorr_outside_band`` (as
    ``analysis.residuals.correlations``), ``pattern_ratio`` and ``input_ratio``
    (RMS of the AR-predictable and the input-explained part of the innovation,
    over the noise scale), ``white``, ``independent_of_input`` (module docstring).
    """
    d = family.data
    s = slice(start, None)
    e = family.whiteness_residual(ev, start) / d.scale
    if corr is None:  # the band tests, unless the caller has them (``correlations(...)["summary"]``)
        corr = correlations(e, d.U[s], d.outputs, d.inputs)["summary"]
    fir = _fir_pattern(e, d.U[s])
    out = {}
    for j, c in enumerate(d.outputs):
        sm = dict(corr[c])
        pat = _ar_pattern(e[:, j])
        sm["pattern_ratio"] = round(pat, 4)
        sm["input_ratio"] = round(float(fir[j]), 4)
        sm["white"] = bool(sm["autocorr_outside_band"] <= BAND_FRACTION or pat <= PATTERN_MARGIN)
        sm["independent_of_input"] = bool(sm["crosscorr_outside_band"] <= BAND_FRACTION
                                          or fir[j] <= PATTERN_MARGIN)
        out[c] = sm
    return out


def stretch_check(err: np.ndarray, band: np.ndarray, width: float, h: float) -> dict:
    """The verdict's rule on one stretch of errors, as arrays per channel (the live monitor's window).

    ``err`` (n, n_y): errors over the error scale s_c (``analysis.data.error_scale``); ``band`` (n_y,):
    their RMS under noise alone (1 for the k-step errors; for one-step innovations, the filter's
    innovation standard deviation over s_c). Returns ``peak_ratio`` (n_y,), the largest moving RMS over
    ``width`` s in band units (a failure window where it exceeds ``FAIL_RATIO``: :func:`kstep_failures`);
    ``autocorr_outside_band`` (n_y,), the share of lags 1…``MAX_LAG`` outside the 99 % band;
    ``pattern_ratio`` (n_y,), the RMS of the AR(``AR_ORDER``)-predictable part over s_c; and ``white``
    (n_y,) bool, decided as :func:`residual_summary` decides it (the band test fails **and** the pattern
    exceeds ``PATTERN_MARGIN``).
    """
    err = np.asarray(err, float)
    n, ny = err.shape
    peak = band_ratio(err, np.asarray(band, float), width, h).max(axis=0)
    x = err - err.mean(axis=0)
    var = np.maximum((x * x).sum(axis=0), 1e-300)
    lags = min(MAX_LAG, n - 1)
    bound = CONFIDENCE_Z / np.sqrt(n)
    outside = np.mean([np.abs((x[k:] * x[:-k]).sum(axis=0) / var) > bound for k in range(1, lags + 1)], axis=0)
    pattern = np.array([_ar_pattern(err[:, j]) for j in range(ny)])
    white = (outside <= BAND_FRACTION) | (pattern <= PATTERN_MARGIN)
    return {"peak_ratio": peak, "autocorr_outside_band": outside, "pattern_ratio": pattern, "white": white}


# --------------------------------------------------------------------------- free run
def _free_run_columns(family, effects, fits, ctx, x0, start, run, r0):
    """Sensitivity columns of the normalised free-run error: initial state (free), fitted parameters (per σ)."""
    cols, lo, hi, names = [], [], [], []
    for i in family.free_state_slots_for(effects):
        hstep = family.state_step(i)
        x = x0.copy()
        x[i] += hstep
        cols.append(((run(effects, x) - r0) / hstep).ravel())
        lo.append(-np.inf)
        hi.append(np.inf)
        names.append(None)
    for k, f in enumerate(fits):
        if f.vector_sigma is None or not f.sig.smooth:
            continue
        _, vhi = f.sig.bounds(ctx)
        for j, sj in enumerate(np.asarray(f.vector_sigma, float)):
            if not np.isfinite(sj) or sj <= 0:
                continue
            v = np.asarray(f.vector, float).copy()
            step = sj if v[j] + sj <= vhi[j] else -sj
            v[j] += step
            effs = list(effects)
            effs[k] = Effect(f.sig.id, f.sig.to_params(v, ctx))
            cols.append(((run(effs, x0) - r0) / (step / sj)).ravel())  # per σ
            reach = max(PARAM_SIGMAS, PARAM_REL_FLOOR * abs(float(f.vector[j])) / sj)
            lo.append(-reach)
            hi.append(reach)
            names.append(f.sig.id)
    return cols, lo, hi, names


def _solve(r0, cols, lo, hi):
    """Bounded linear least squares: the corrected error and the coefficients."""
    if not cols:
        return r0, np.zeros(0)
    J = np.column_stack(cols)
    norm = np.maximum(np.linalg.norm(J, axis=0), 1e-300)
    sol = lsq_linear(J / norm, -r0.ravel(), bounds=(np.array(lo) * norm, np.array(hi) * norm),
                     method="bvls" if J.shape[1] < 40 else "trf")
    delta = sol.x / norm
    return (r0.ravel() + J @ delta).reshape(r0.shape), delta


def free_run_check(family, ev, fits, ctx, start: int, suspects=()) -> dict:
    """The free-run error after the initial state and the fitted parameters are re-estimated on it.

    Returns {"channels": {c: RMS ratio to s_c}, "peak_ratio", "failures": windows,
    "uncorrected": {c: RMS ratio before the correction}, "within_noise": bool,
    "parameters": {effect: shift in σ}, "suspects": [...], "_error": the corrected error (n − start, n_y)
    over s_c, which :func:`judge` moves to ``Verdict.free_run_error``}. ``fits``: the verdict's
    ``discover.Fit`` s. ``suspects``: signatures tried, when the free run fails, one at a
    time as one more column of the correction (linearised at the signature's probe and
    bounded by its bounds); those that bring the free run within the noise are listed,
    best first, with the value the free run asks for.

    A parameter may move by ± ``PARAM_SIGMAS`` σ of its k-step fit or 1 % of its value
    (``PARAM_REL_FLOOR``), whichever is wider: the k-step σ counts the errors as noise, and
    a free double integrator with gravity (the SCARA's quill) drifts 0.3 m in 8 s from a
    payload 0.5 g off, 4 k-step σ, while a 1.5 kg payload is known to 0.03 %.
    """
    d = family.data
    s = slice(start, None)
    x0 = np.asarray(family.initial_free_state(ev, start), float)
    effects = [f.effect for f in fits]
    width = family.horizon * d.h

    def run(effs, x):
        return (family.simulate_from(effs, x, start)[s] - d.Y[s]) / d.scale

    r0 = run(effects, x0)
    cols, lo, hi, names = _free_run_columns(family, effects, fits, ctx, x0, start, run, r0)
    r, delta = _solve(r0, cols, lo, hi)
    shifts: dict = {}
    for nm, dv in zip(names, delta):
        if nm is not None:
            shifts.setdefault(nm, []).append(round(float(dv), 3))
    ratio = np.sqrt(np.mean(r * r, axis=0))
    fails = failure_windows(d.t[s], r, np.ones(len(d.outputs)), d.outputs, width, d.h)
    found = []
    if fails:
        have = {f.sig.id for f in fits}
        for sig in suspects:
            if sig.id in have or not sig.smooth or family.kind not in sig.kinds:
                continue
            probe = np.asarray(sig.probe(ctx), float)
            slo, shi = sig.bounds(ctx)
            if probe.size != 1 or probe[0] == 0:
                continue
            trial = [*effects, Effect(sig.id, sig.to_params(probe, ctx))]
            if family.free_state_slots_for(trial) != family.free_state_slots_for(effects):
                continue  # the effect adds states (a lag, a mode): not one column of this correction
            col = (run(trial, x0) - r0).ravel()
            b = sorted([float(slo[0] / probe[0]), float(shi[0] / probe[0])])
            rs, ds = _solve(r0, [*cols, col], [*lo, b[0]], [*hi, b[1]])
            fw = failure_windows(d.t[s], rs, np.ones(len(d.outputs)), d.outputs, width, d.h)
            if not fw and abs(float(ds[-1])) >= NEGLIGIBLE:  # a negligible size is no lead (discover.negligible)
                value = sig.to_params(probe * ds[-1], ctx)
                found.append({"effect": sig.id, "params": {k: float(v) for k, v in value.items()},
                              "vector": [float(x) for x in probe * ds[-1]],
                              "free_run_ratio": round(float(np.max(np.sqrt(np.mean(rs * rs, axis=0)))), 4)})
        found.sort(key=lambda x: x["free_run_ratio"])
    return {"_error": r,  # the corrected error (n − start, n_y) over s_c: the free-run curves (``Verdict.free_run_error``)
            "channels": {c: round(float(v), 4) for c, v in zip(d.outputs, ratio)},
            "uncorrected": {c: round(float(v), 4) for c, v in zip(d.outputs, np.sqrt(np.mean(r0 * r0, axis=0)))},
            "peak_ratio": round(max([w["peak_ratio"] for w in fails], default=float(np.max(ratio))), 3),
            "failures": fails, "within_noise": not fails, "parameters": shifts, "suspects": found}


# --------------------------------------------------------------------------- the verdict
@dataclass(frozen=True)
class Verdict:
    """The one judgement of a record (module docstring); ``to_json`` is the JSON's ``judgement``."""

    explained: bool
    reasons: tuple[str, ...]
    startup: dict
    prediction: dict
    failures: list[dict]
    free_run: dict
    residuals: dict
    extra: dict = field(default_factory=dict)
    free_run_error: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_json(self, whole: bool = False) -> dict:
        """The JSON's ``judgement``; ``whole``: with the k-step ``failures`` and the ``residuals`` too (which
        the analysis JSON gives at its top level), so that one object carries every panel's message."""
        out = {"explained": self.explained, "reasons": list(self.reasons),
               "startup": {k: v for k, v in self.startup.items() if k != "index"},
               "prediction": self.prediction, "free_run": self.free_run}
        if whole:
            out["failures"] = self.failures
            out["residuals"] = self.residuals
        return out


def prediction_within_noise(ev, noise_floor) -> tuple[bool, dict]:
    """The spec §3.1 test of the k-step cost (mean and per channel), with the ratios it uses."""
    floor = float(np.mean(noise_floor))
    per = np.maximum(np.broadcast_to(np.asarray(noise_floor, float), ev.cost_channels.shape), 1.0)
    ok = bool(ev.cost <= EXPLAINED_MARGIN * floor and np.all(ev.cost_channels <= CHANNEL_EXPLAINED * per))
    return ok, {"cost_ratio": round(float(ev.cost / floor), 4) if floor > 0 else None,
                "channel_ratio": [round(float(v), 4) for v in ev.cost_channels / per]}


def judge(family, ev, noise_floor, fits=(), ctx=None, terms=None, suspects=()) -> Verdict:
    """Judge the model ``ev`` (the model with the verdict's ``fits``) on its record (module docstring).

    ``suspects``: signatures the free run may point to when it fails (:func:`free_run_check`).
    """
    d = family.data
    st = startup(family, ev)
    i0 = st["index"]
    ok_pred, pred = prediction_within_noise(ev, noise_floor)
    pred["channel_ratio"] = dict(zip(d.outputs, pred["channel_ratio"]))
    pred["horizon_s"] = round(family.horizon * d.h, 6)
    fails = kstep_failures(family, ev, i0)
    res = residual_summary(family, ev, i0)
    fr = free_run_check(family, ev, list(fits), ctx, i0, suspects)
    free_err = fr.pop("_error")
    reasons = []
    if not ok_pred:
        reasons.append("prediction")
    if fails:
        reasons.append("failure_windows")
    if not fr["within_noise"]:
        reasons.append("free_run")
    if not all(v["white"] for v in res.values()):
        reasons.append("residual_pattern")
    if not all(v["independent_of_input"] for v in res.values()):
        reasons.append("residual_input")
    if terms:
        reasons.append("terms")
    return Verdict(not reasons, tuple(reasons), st, pred, fails, fr, res, free_run_error=free_err)


# --------------------------------------------------------------------------- in words (spec §3.1)
def unexplained(outputs, disc, verdict: list[str], terms: list[dict] | None,
                searched: bool, judgement: Verdict) -> dict:
    """The §3.1 object: what the final model leaves, where, and the terms the data supports.

    ``reasons`` (added to §3.1): which parts of the one judgement failed (``analysis.verdict``):
    ``prediction``, ``failure_windows``, ``free_run``, ``residual_pattern``, ``residual_input``, ``terms``.
    """
    floor = float(np.mean(disc.noise_floor))
    per = np.maximum(np.broadcast_to(np.asarray(disc.noise_floor, float), disc.final.cost_channels.shape), 1.0)
    ratio = disc.final.cost_channels / per
    order = np.argsort(-ratio)
    v = judgement
    fr = v.free_run
    chans = [outputs[j] for j in order if ratio[j] > CHANNEL_EXPLAINED]
    for w in v.failures:
        chans += [c for c in w["channels"] if c not in chans]
    free_bad = sorted({c for w in fr["failures"] for c in w["channels"]}, key=lambda c: -fr["channels"][c])
    chans += [c for c in free_bad if c not in chans]
    for c, sm in v.residuals.items():
        if (not sm["white"] or not sm["independent_of_input"]) and c not in chans:
            chans.append(c)
    chans = chans or [outputs[int(order[0])]]
    base = disc.baseline.cost
    remaining = float(min(1.0, np.sqrt(max(disc.final.cost, 0.0) / base))) if base > 0 else 1.0
    model = f"The model with {', '.join(verdict)}" if verdict else "The nominal model"
    if "prediction" in v.reasons:
        text = (f"{model} still misses: its prediction error is {np.sqrt(disc.final.cost / floor):.1f}× what noise "
                f"explains ({100 * remaining:.0f} % of the nominal model's error is left, worst in "
                f"{', '.join(chans)}), and no further effect of the library removes a significant part of it.")
    else:
        text = (f"{model} predicts {v.prediction['horizon_s']:g} s ahead within the noise on average, "
                "but not everywhere:")
        parts = []
        if v.failures:
            w = v.failures[0]
            parts.append(f"the prediction leaves the noise band in {len(v.failures)} window"
                         f"{'s' if len(v.failures) > 1 else ''} (worst {w['t0']:.2f}–{w['t1']:.2f} s, "
                         f"{w['peak_ratio']:.0f}× the noise)")
        if "free_run" in v.reasons:
            w = fr["failures"][0]
            worst = free_bad[0] if free_bad else w["channels"][0]
            parts.append(f"its free run (simulated from {v.startup['to_s']:.2f} s on the measured input, its "
                         f"initial state and fitted parameters re-estimated) parts from the record by "
                         f"{fr['channels'][worst]:.1f}× the noise in {worst} on average and {w['peak_ratio']:.0f}× "
                         f"at worst ({w['t0']:.2f}–{w['t1']:.2f} s): a slow effect the short prediction hides")
            if fr.get("suspects"):
                sp = fr["suspects"][0]
                vals = ", ".join(f"{k} {x:.3g}" for k, x in sp["params"].items())
                parts.append(f"the free run points to {sp['effect']} ({vals}, estimated from the free run; with it "
                             f"the free run stays within {sp['free_run_ratio']:.1f}× the noise): switch it on to check")
        pat = [c for c, sm in v.residuals.items() if not sm["white"]]
        if pat:
            parts.append(f"the residual of {', '.join(pat)} has a pattern in time larger than half the noise")
        dep = [c for c, sm in v.residuals.items() if not sm["independent_of_input"]]
        if dep:
            parts.append(f"the residual of {', '.join(dep)} follows the input")
        if "terms" in v.reasons and not parts:
            parts.append("a term of clear form is left")
        text += " " + "; ".join(parts) + "."
    if verdict:
        text += (f" {', '.join(verdict)} {'removes' if len(verdict) == 1 else 'remove'} part of the error but the "
                 "residual left is structured, so the record is not called explained.")
    terms = list(terms or [])
    if terms:
        t = terms[0]
        text += (f" The data supports a term of the form {t['expression']} entering {t['enters']} "
                 f"(coefficient {t['coefficient']:.3g}; {t['physics']}), which removes "
                 f"{100 * t['error_reduction']:.0f} % of what is left: write it as a user effect "
                 "(armlab analyze --effects FILE.toml) to fit and name it.")
    elif searched:
        text += (" No candidate term of the dictionary (powers and |θ̇|θ̇ of the rate, springs, Stribeck, cogging "
                 "harmonics, a torque gain, sensor gains) is significant: look at the failure windows and the "
                 "residual spectrum, or check the rig file (armlab identify).")
    return {"text": text, "remaining": round(remaining, 4), "channels": chans, "terms": terms,
            "reasons": list(v.reasons)}
