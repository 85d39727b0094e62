"""``analyze(rig, record)``: the analysis contract of spec §3, as a Python API.

The server and ``armlab analyze`` call this. The result's ``to_json()`` is the
contract's JSON object (``rig``, ``baseline``, ``candidates``, ``verdict``,
``final``, ``explained``/``unexplained``) plus documented extra keys (``model``,
``effects``, ``ladder``, ``residuals``, ``failures``, ``judgement``,
``evaluations``, ``elapsed_s``); ``series()`` gives the curves the dashboard
plots (measured, model, residuals, spectra). ``explained``, ``unexplained``,
``residuals`` and ``failures`` all come from one judgement,
``AnalysisResult.judgement`` (``analysis.verdict``), computed once.

Error metric. "Baseline" and "final" fit per channel are those of the
k-step-ahead prediction (k = ``horizon_s``), MATLAB ``compare(data, sys, k)``:
a free run of a hub that is a double integrator drifts without bound for any
model error, so its fit says little; it is reported too (``free_run``), and the
verdict judges it after re-estimating the initial state and the fitted
parameters on it (``analysis.verdict.free_run_check``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from analysis import discover
from analysis.arm import ArmFamily, Nominal, TERMS
from analysis.data import AnalysisInputError, Data, prepare
from analysis.discover import LAST_RESORT, Engine, error_reduction
from analysis.residuals import channel_metrics, correlations, spectrum
from analysis.verdict import (  # noqa: F401  (the margins: re-exported, docs/analysis.md names them here)
    CHANNEL_EXPLAINED, EXPLAINED_MARGIN, Verdict, judge, kstep_failures, prediction_within_noise, unexplained,
)
from analysis.verdict import residual_summary, startup
from analysis.scara import ScaraFamily, torque_residual
from analysis.signatures import SIGNATURES
from analysis.signatures.base import window_torque
from plant.effects import Effect, get_effect
from plant.effects.user import dumps_effects, effect_table, merge_effects, rig_effects
from plant.flexarm.structure import nominal_structure
from plant.measurement import Record
from plant.rig import FlexArmRig, Rig

Progress = Callable[[float, str], None]


@dataclass
class AnalysisResult:
    rig: Rig
    data: Data
    family: object
    discovery: discover.Discovery
    structure: list[dict]
    elapsed_s: float
    context: object
    extra: dict = field(default_factory=dict)
    _judgement: Verdict | None = field(default=None, repr=False)

    @property
    def judgement(self) -> Verdict:
        """The one verdict on the record (``analysis.verdict``), computed once and read by every panel."""
        if self._judgement is None:
            disc = self.discovery
            sigs = self.extra.get("_signatures") or SIGNATURES
            suspects = [sg for sg in sigs.values() if sg.id not in LAST_RESORT]
            self._judgement = judge(self.family, disc.final, disc.noise_floor, disc.verdict, self.context,
                                    self.extra.get("terms"), suspects)
        return self._judgement

    def judgement_of(self, ev, fits=()) -> Verdict:
        """The same judgement of another model of this record (``fits``: its effects' ``discover.Fit`` s)."""
        return judge(self.family, ev, self.discovery.noise_floor, list(fits), self.context)

    def judgement_for(self, effects: list[Effect], ev=None) -> Verdict:
        """The judgement of the model with exactly ``effects`` (the dashboard's switches).

        The verdict's own model (the same effects at the joint fit's values) gets the verdict itself,
        computed once; any other model the same rule (``analysis.verdict.judge``), its free run
        re-estimating the parameters of the effects that are the verdict's fits and holding the rest.
        """
        disc = self.discovery
        if discover._key(list(effects)) == discover._key([f.effect for f in disc.verdict]):
            return self.judgement
        ev = ev if ev is not None else self.family.evaluate(list(effects))
        fitted = {discover._key([f.effect]): f for f in disc.verdict}
        fits = [fitted.get(discover._key([e]), _Held(e)) for e in effects]
        return self.judgement_of(ev, fits)

    @property
    def start(self) -> int:
        """First sample judged: the end of the filter's start-up (``Verdict.startup``), for every model shown.

        Taken from the judgement when it exists, else from the start-up alone (the switches of a
        session shown without a search need the start, not the whole judgement)."""
        if self._judgement is not None:
            return int(self._judgement.startup["index"])
        if "_startup" not in self.extra:
            self.extra["_startup"] = startup(self.family, self.discovery.final)
        return int(self.extra["_startup"]["index"])

    # ----------------------------------------------------------------- contract
    def _channels(self, ev) -> dict:
        return {c: {"nrmse": round(float(v), 6), "fit_percent": round(100.0 * (1.0 - float(v)), 3)}
                for c, v in zip(self.data.outputs, ev.nrmse)}

    def _free_channels(self, ev) -> dict:
        fam, d = self.family, self.data
        s = slice(fam.burn, None)
        return channel_metrics(d.Y[s], fam.free_run(ev)[s], d.outputs)

    def _fit_percent(self, ev) -> float:
        """One number per model: the mean fit % over the output channels."""
        ch = self._channels(ev)
        return float(np.mean([v["fit_percent"] for v in ch.values()]))

    def _candidate(self, f: discover.Fit, base_ev) -> dict:
        """One ranked candidate. An effect of the verdict reports the joint fit's values (``params``,
        ``uncertainty``, and the explanation quotes them); its value fitted alone is kept beside them
        (``solo_params``, ``solo_uncertainty``) when it differs. ``error_reduction`` stays the
        effect's alone (the ranking of spec §3)."""
        disc = self.discovery
        er = error_reduction(base_ev.cost, f.cost)
        joint = next((g for g in disc.verdict if g.sig.id == f.sig.id), None)
        shown, after = f, f.evaluation
        if joint is not None:
            shown, after = joint, self._alone(joint)
        sig = shown.sig
        edef = get_effect(sig.id, self.rig.kind)
        sigma = _param_sigma(shown, self.context)
        info = {"params": shown.params, "sigma": sigma, "vector": shown.vector, "vector_sigma": shown.vector_sigma,
                "cost_before": base_ev.cost, "cost_after": after.cost,
                "error_reduction": error_reduction(base_ev.cost, after.cost),
                "fit_before": self._fit_percent(base_ev), "fit_after": self._fit_percent(after)}
        try:
            text = sig.explain(info, sig.evidence(self.context), self.context)
        except Exception as exc:  # an explanation must never sink the analysis
            text = f"{edef.physics}. (Explanation unavailable: {exc}.)"
        out = {"effect": sig.id, "params": _jsonable(shown.params), "uncertainty": _jsonable(sigma),
               "error_reduction": round(er, 4), "significant": bool(disc.significant_alone.get(sig.id, False)),
               "cost": round(f.cost, 6), "fitted": "full" if f.full else "one Gauss–Newton step",
               "physics": edef.physics, "explanation": text}
        if joint is not None:
            out["params_from"] = "joint fit of the verdict"
            out["joint_error_reduction"] = round(info["error_reduction"], 4)
            if _jsonable(f.params) != out["params"]:
                out["solo_params"] = _jsonable(f.params)
                out["solo_uncertainty"] = _jsonable(_param_sigma(f, self.context))
        else:
            out["params_from"] = "fitted alone"
        return out

    def _alone(self, fit: discover.Fit):
        """The nominal model with only this effect, at its (joint) value: what the explanation quotes."""
        cache = self.extra.setdefault("_alone", {})
        key = discover._key([fit.effect])
        if key not in cache:
            cache[key] = self.family.evaluate([fit.effect])
        return cache[key]

    def to_json(self) -> dict:
        disc = self.discovery
        base = disc.baseline
        out = {
            "rig": self.rig.name,
            "baseline": {"channels": self._channels(base), "free_run": self._free_channels(base),
                         "cost": round(base.cost, 6)},
            "candidates": [self._candidate(f, base) for f in disc.candidates],
            "verdict": [f.sig.id for f in disc.verdict],
            "final": {"channels": self._channels(disc.final), "free_run": self._free_channels(disc.final),
                      "cost": round(disc.final.cost, 6)},
        }
        v = self.judgement
        terms = self.extra.get("terms")
        out["explained"] = v.explained
        if not v.explained:
            out["unexplained"] = unexplained(self.data.outputs, disc, out["verdict"], terms,
                                             self.extra.get("terms_searched", False), v)
        out["effects"] = [{"effect": f.sig.id, "params": _jsonable(f.params),
                           "uncertainty": _jsonable(_param_sigma(f, self.context))} for f in disc.verdict]
        out["ladder"] = [{"step": name, "cost": round(ev.cost, 6), "fit_percent": round(self._fit_percent(ev), 3)}
                         for name, ev in disc.ladder]
        fam = self.family
        out["model"] = {
            "kind": self.rig.kind,
            "metric": f"{fam.horizon}-step-ahead prediction ({fam.horizon * self.data.h:g} s), "
                      "normalised by each channel's noise",
            "horizon_s": fam.horizon * self.data.h,
            "noise_std": dict(zip(self.data.outputs, map(float, self.data.sigma))),
            "noise_floor_cost": round(float(np.mean(disc.noise_floor)), 6),
            "structure": self.structure,
        }
        if isinstance(self.rig, FlexArmRig):
            out["model"]["nominal"] = fam.nominal.describe(self.rig.model.modes)
        out["residuals"] = v.residuals
        out["failures"] = {"baseline": self.failures(base), "final": v.failures,
                           "free_run": v.free_run["failures"]}
        out["judgement"] = v.to_json()
        if self.extra.get("span"):
            out["span"] = self.extra["span"]
        if self.extra.get("free_run_lead"):
            out["judgement"]["free_run_lead"] = _jsonable(self.extra["free_run_lead"])
        if "terms_error" in self.extra:
            out["terms_error"] = self.extra["terms_error"]
        if "terms_s" in self.extra:
            out["terms_s"] = round(self.extra["terms_s"], 3)
        if self.extra.get("user_effects"):
            # the user effects this analysis fitted, as a file (spec §3.2): the page's switches send it along
            # so that a stored result still simulates after a restart, and "save into a rig version" starts here
            ues = self.extra["user_effects"]
            fitted = {f.sig.id: f.params for f in [*disc.candidates, *disc.verdict]}
            out["user_effects"] = {"ids": [u.id for u in ues], "toml": dumps_effects(ues),
                                   "fitted_toml": dumps_effects(ues, fitted),
                                   "tables": {u.name: effect_table(u) for u in ues}}
        out["evaluations"] = disc.evaluations
        out["elapsed_s"] = round(self.elapsed_s, 3)
        return out

    # ----------------------------------------------------------------- for plots
    def residuals(self, ev, summary: dict | None = None) -> dict:
        """Correlations of the innovations after the start-up; ``summary`` judged as the verdict judges
        (``summary``: the judgement's ``residuals`` of ``ev``, when the caller has it)."""
        fam, d = self.family, self.data
        s = slice(self.start, None)
        out = correlations(fam.whiteness_residual(ev, self.start) / d.scale, d.U[s], d.outputs, d.inputs)
        if summary is None:
            summary = (self.judgement.residuals if ev is self.discovery.final
                       else residual_summary(fam, ev, self.start, out["summary"]))
        out["summary"] = summary
        return out

    def failures(self, ev) -> list[dict]:
        """k-step failure windows of the model ``ev``, judged as the verdict judges (``analysis.verdict``)."""
        if ev is self.discovery.final:
            return self.judgement.failures
        return kstep_failures(self.family, ev, self.start)

    def series(self, ev=None, max_points: int = 4000, verdict: Verdict | None = None) -> dict:
        """Decimated curves for the dashboard: measured, model (k-step), free run, residual spectra.

        ``verdict``: the judgement of ``ev`` (default: the verdict, for its model); its corrected free run
        is ``free_run`` (null before the judged start), and ``correlations.summary`` is its ``residuals``."""
        ev = ev or self.discovery.final
        if verdict is None and ev is self.discovery.final:
            verdict = self.judgement
        fam, d = self.family, self.data
        step = max(1, d.n // max_points)
        sl = slice(None, None, step)
        base = self.discovery.baseline
        out = {
            "t": d.t[sl].tolist(),
            "channels": list(d.outputs),
            "measured": {c: d.Y[sl, j].tolist() for j, c in enumerate(d.outputs)},
            "baseline": {c: base.pred[sl, j].tolist() for j, c in enumerate(d.outputs)},
            "model": {c: ev.pred[sl, j].tolist() for j, c in enumerate(d.outputs)},
            "spectrum": spectrum(d.Y[self.start:] - ev.pred[self.start:], d.h, d.outputs),
            "correlations": self.residuals(ev, None if verdict is None else verdict.residuals),
        }
        if verdict is not None:
            if verdict.free_run_error is not None:
                i0 = int(verdict.startup["index"])
                free = np.full(d.Y.shape, np.nan)
                free[i0:] = d.Y[i0:] + verdict.free_run_error * d.scale
                out["free_run"] = {c: [None if not np.isfinite(x) else float(x) for x in free[sl, j]]
                                   for j, c in enumerate(d.outputs)}
                out["free_run_from_s"] = float(d.t[i0])
        return out


def within_noise(disc: discover.Discovery) -> bool:
    """Does the model with the verdict predict the record (k-step) within its noise? (spec §3.1, one part
    of ``analysis.verdict``'s judgement: on average and in every channel.)"""
    return prediction_within_noise(disc.final, disc.noise_floor)[0]


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def _param_sigma(f: discover.Fit, ctx) -> dict:
    """Standard deviations in the effect's own parameters, by propagating the vector's."""
    if f.vector_sigma is None:
        return {}
    out: dict = {}
    base = f.sig.to_params(f.vector, ctx)
    for name, val in base.items():
        if isinstance(val, (list, tuple)):
            out[name] = [float(s) for s in f.vector_sigma]
            continue
        # numerical propagation through to_params (handles 1/k, hypot, …)
        dv = np.zeros_like(f.vector)
        var = 0.0
        for j in range(f.vector.size):
            h = max(1e-6 * abs(f.vector[j]), 1e-12)
            dv[:] = 0
            dv[j] = h
            d = (f.sig.to_params(f.vector + dv, ctx)[name] - val) / h
            var += (d * f.vector_sigma[j]) ** 2
        out[name] = float(np.sqrt(var))
    return out


MAX_SECONDS = 60.0  # longer records: the most excited span of this length is analysed


def _most_excited(record: Record, rig: Rig) -> tuple[Record, dict | None]:
    """A record no longer than MAX_SECONDS: the span where the commands vary most (the cost is linear in length)."""
    n_max = int(round(MAX_SECONDS * rig.sampling.rate))
    if record.n <= n_max:
        return record, None
    U = record.matrix(rig.input_channels)
    U = (U - U.mean(axis=0)) / np.maximum(U.std(axis=0), 1e-12)
    power = np.cumsum(np.concatenate([[0.0], (np.diff(U, axis=0) ** 2).sum(axis=1)]))
    step = max(1, n_max // 10)
    starts = np.arange(0, record.n - n_max + 1, step)
    best = int(starts[np.argmax(power[starts + n_max - 1] - power[starts])])
    span = record.slice(best, best + n_max)
    return span, {"from_s": float(span.t[0]), "to_s": float(span.t[-1]),
                  "reason": f"the record is {record.duration:.0f} s long; the {MAX_SECONDS:g} s where the commands "
                            "vary most are analysed"}


STRUCTURES = ("consistent", "linear", "softening")
SWITCH_RATIO = 0.5  # another structure must halve the error to replace the physics default


def _structures(rig: FlexArmRig) -> list[Nominal]:
    """The physics default first (the nominal structure's mode set, consistent second order), then the rest.

    The mode set is the rig's nominal structure (``plant.flexarm.structure``,
    the same for ``modes``, ``identify``, the controllers and the simulated
    driver) and is tried first. The other set is tried on the record too, even
    when the rig file names a boundary (the spec's example file names
    "clamped-free", and users copy it), and it replaces the first only if it
    halves the error (``SWITCH_RATIO``): a truncated basis is a numerical
    choice, not a physical effect, so the record decides. The pinned-free
    modes are exact for the hub-free vibration; a slow, quasi-static
    deflection (smooth tracking) is spanned better by the clamped-free ones.
    """
    first = nominal_structure(rig).boundary
    bases = [first] + [b for b in ("pinned-free", "clamped-free") if b != first]
    return [Nominal(b, t) for b in bases for t in STRUCTURES]


def _choose_structure(rig: FlexArmRig, data: Data, progress: Progress, effects: list[Effect] = (),
                      rows_out: list | None = None) -> tuple[ArmFamily, list[dict]]:
    """Evaluate the model in each numerical structure (not a physical effect) and pick one.

    The physics default stays unless another structure at least halves the
    error: a wrong structure costs tens of times the noise (the nonlinear terms
    at a few rad/s, the root strain of a truncated basis), while a hidden
    effect dominates the error and makes all structures look alike — a small
    advantage then says nothing about the structure.
    """
    fams, rows = [], []
    for nom in _structures(rig):
        fam = ArmFamily(rig, data, nom)
        ev = fam.evaluate(list(effects))
        fams.append((ev.cost, fam))
        rows.append({"boundary": nom.boundary, "terms": nom.terms, "description": TERMS[nom.terms],
                     "cost": round(ev.cost, 6)})
    progress(0.1, "chose the nominal model's structure")
    i = int(np.argmin([c for c, _ in fams]))
    if fams[i][0] > SWITCH_RATIO * fams[0][0]:
        i = 0
    for j, r in enumerate(rows):
        r["chosen"] = j == i
    return fams[i][1], rows


def signatures_for(user_effects=()) -> dict:
    """The library's signatures, the plugins' and those of ``user_effects`` (registered here)."""
    from analysis.usersig import plugin_signature, user_signature  # noqa: F401
    from plant.effects import PLUGIN_SIGNATURES, load_plugins, register_user

    load_plugins()
    sigs = dict(SIGNATURES)
    sigs.update(PLUGIN_SIGNATURES)
    register_user(user_effects)
    for ue in user_effects:
        sigs[ue.id] = user_signature(ue)
    return sigs


def analyze(rig: Rig, record: Record, progress: Progress | None = None, workers: int = 2,
            user_effects=(), terms: bool = True) -> AnalysisResult:
    """Compare the rig's model with a record and find the missing effects (spec §3).

    ``user_effects``: ``plant.effects.user.UserEffect`` s (spec §3.2), fitted,
    screened and laddered with the library, beside those the rig file carries
    (its ``[effect.NAME]`` tables: a rig version saved with a user effect; one
    given here replaces the rig's of the same name). ``terms``: when the record is not
    explained, search the form of the missing term (``analysis.terms``).

    Raises
    ------
    AnalysisInputError
        A rig/record mismatch, a record too short or too quiet, non-uniform time.
    """
    progress = progress or (lambda f, m: None)
    t0 = time.perf_counter()
    progress(0.0, "checking the record")
    user_effects = merge_effects(rig_effects(rig), user_effects)
    record, span = _most_excited(record, rig)
    data = prepare(rig, record)
    if isinstance(rig, FlexArmRig):
        family, structure = _choose_structure(rig, data, progress)
        windows = window_torque
    else:
        family, structure = ScaraFamily(rig, data), []
        windows = torque_residual
    sigs = signatures_for(user_effects)
    for eid, edef in _plugin_defs(rig, sigs):
        from analysis.usersig import plugin_signature
        sg = plugin_signature(edef, rig)
        if sg is not None:
            sigs[eid] = sg
    extra: dict = {}
    engine = Engine(family, progress, workers=workers)
    try:
        disc = discover.run(family, engine, windows, signatures=sigs)
        if isinstance(rig, FlexArmRig) and disc.verdict:
            # the structure again, now with the effects in: hidden effects may have masked it
            found = [f.effect for f in disc.verdict]
            fam2, rows2 = _choose_structure(rig, data, lambda f, m: None, found)
            if fam2.nominal != family.nominal:
                progress(0.92, f"structure revised to {fam2.nominal.describe(rig.model.modes)}; searching again")
                engine.close()
                family, structure = fam2, rows2
                engine = Engine(family, progress, workers=workers)
                disc = discover.run(family, engine, windows, signatures=sigs)
        ctx = discover.make_context(family, disc.baseline, windows)
        disc, extra["free_run_lead"], judged = _follow_the_free_run(family, engine, disc, ctx, sigs, progress)
        if terms and isinstance(rig, FlexArmRig) and not within_noise(disc):
            from analysis.terms import search
            progress(0.95, "searching the form of the missing term")
            t1 = time.perf_counter()
            try:
                extra["terms"] = search(family, engine, list(disc.verdict), disc.final, disc.baseline,
                                        disc.noise_floor, windows)
                extra["terms_searched"] = True
            except (np.linalg.LinAlgError, ValueError) as exc:  # the search must not sink the library's answer
                extra["terms"], extra["terms_error"] = [], f"term search failed: {exc}"
            extra["terms_s"] = time.perf_counter() - t1
    finally:
        engine.close()
    progress(1.0, "done")
    if span:
        extra["span"] = span
    extra["_signatures"] = sigs
    extra["user_effects"] = list(user_effects)
    res = AnalysisResult(rig, data, family, disc, structure, time.perf_counter() - t0, ctx, extra)
    if not extra.get("terms"):  # the judgement made on the way is the final one (terms would add a reason)
        res._judgement = judged
    return res


LEAD_COST_RATIO = 1.1  # the k-step error may grow by this much at most when a free-run lead is adopted


def _follow_the_free_run(family, engine: Engine, disc: discover.Discovery, ctx, sigs: dict,
                         progress: Progress) -> tuple[discover.Discovery, dict | None, Verdict]:
    """When the free run fails and points to a library effect (``free_run.suspects``), adopt it.

    A slow effect (viscous friction on a heavy arm) hardly changes a 0.2 s prediction, so the
    k-step search may miss it or take a stand-in; the free run sees it. The lead is fitted with
    the verdict on the k-step error and the stand-in dropped by the backward check
    (``discover.adopt``); the new model is kept only if its free run is then within the noise and
    its k-step error at most ``LEAD_COST_RATIO`` × the old. Either way the lead is reported.
    Returns the discovery, the lead (or None) and the judgement of the discovery returned.
    """
    suspects = [sg for sg in sigs.values() if sg.id not in LAST_RESORT]
    v = judge(family, disc.final, disc.noise_floor, disc.verdict, ctx, None, suspects)
    leads = v.free_run.get("suspects") or []
    if v.free_run["within_noise"] or not leads:
        return disc, None, v
    lead = leads[0]
    sig = sigs[lead["effect"]]
    progress(0.94, f"the free run points to {sig.id}; fitting it with the verdict")
    vector = np.array(lead["vector"], float)
    new = discover.adopt(engine, disc, sig, vector, ctx)
    v2 = judge(family, new.final, new.noise_floor, new.verdict, ctx, None, suspects)
    fit = next((f for f in new.verdict if f.sig.id == sig.id), None)
    ok = bool(v2.free_run["within_noise"] and new.final.cost <= LEAD_COST_RATIO * disc.final.cost
              and fit is not None and not discover.negligible(fit, ctx))
    note = {**lead, "adopted": ok, "verdict_before": [f.sig.id for f in disc.verdict],
            "free_run_peak_before": v.free_run["peak_ratio"], "free_run_peak_after": v2.free_run["peak_ratio"]}
    return (new, note, v2) if ok else (disc, note, v)


def _plugin_defs(rig: Rig, sigs: dict):
    """Registered plugin effects for this rig kind that have no signature yet."""
    from plant.effects import BUILTIN, REGISTRY

    return [(k, e) for k, e in list(REGISTRY.items())
            if k not in BUILTIN and not k.startswith("user:") and k not in sigs and rig.kind in e.kinds]


def analyze_context(rig: Rig, record: Record) -> AnalysisResult:
    """The nominal model on a record, without the search: enough for the effect switches."""
    t0 = time.perf_counter()
    record, _ = _most_excited(record, rig)
    data = prepare(rig, record)
    if isinstance(rig, FlexArmRig):
        family, structure = _choose_structure(rig, data, lambda f, m: None)
        windows = window_torque
    else:
        family, structure, windows = ScaraFamily(rig, data), [], torque_residual
    base = family.evaluate([])
    floor = (data.sigma / data.scale) ** 2
    disc = discover.Discovery(base, [], {}, [], [("nominal", base)], base, floor, 1)
    ctx = discover.make_context(family, base, windows)
    return AnalysisResult(rig, data, family, disc, structure, time.perf_counter() - t0, ctx)


def ghost_states(result: AnalysisResult, effects: list[Effect]) -> tuple[str, np.ndarray, np.ndarray]:
    """(kind, t (n,), states) of the model with ``effects``, for the 3D view's translucent ghost.

    Arm: (n, 1 + N) hub angle and modal coordinates of the model's own k-step
    trajectory (the rig's N modes); SCARA: (n, 3) predicted joint positions.
    """
    ev = result.family.evaluate(list(effects))
    t = result.data.t
    if isinstance(result.rig, FlexArmRig):
        N = result.rig.model.modes
        return "flexible_arm", t, np.ascontiguousarray(ev.pred_states[:, :1 + N])
    return "scara", t, np.ascontiguousarray(ev.pred[:, :3])


def simulate_choice(result: AnalysisResult, effects: list[Effect]) -> dict:
    """Re-run the model with a chosen set of effects (the dashboard's switches): curves, fit and judgement.

    ``judgement`` is ``AnalysisResult.judgement_for`` the choice, whole (``Verdict.to_json(whole=True)``:
    its k-step ``failures`` and ``residuals`` inside): every panel of the page reads its message there;
    ``failures`` is the same list as ``judgement.failures``.
    """
    ev = result.family.evaluate(list(effects))
    base = result.discovery.baseline
    v = result.judgement_for(effects, ev)
    return {"effects": [{"effect": e.id, "params": _jsonable(dict(e.params))} for e in effects],
            "cost": round(ev.cost, 6), "baseline_cost": round(base.cost, 6),
            "error_reduction": round(error_reduction(base.cost, ev.cost), 4),
            "channels": result._channels(ev), "fit_percent": round(result._fit_percent(ev), 3),
            "baseline_fit_percent": round(result._fit_percent(base), 3),
            "is_verdict": v is result._judgement, "judgement": _jsonable(v.to_json(whole=True)),
            "failures": v.failures, "series": result.series(ev, verdict=v)}


@dataclass(frozen=True)
class _Held:
    """An effect of a chosen model that is not one of the verdict's fits: simulated at its value, never
    re-estimated by the free run (``analysis.verdict.free_run_check`` reads ``effect``, ``sig.id``,
    ``sig.smooth`` and ``vector_sigma``)."""

    effect: Effect
    vector_sigma: None = None

    @property
    def sig(self):
        return _HeldSig(self.effect.id)


@dataclass(frozen=True)
class _HeldSig:
    id: str
    smooth: bool = False


__all__ = ["AnalysisInputError", "AnalysisResult", "analyze", "analyze_context", "ghost_states", "simulate_choice",
           "SIGNATURES"]
