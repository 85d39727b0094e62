"""Discovery: which library effects does the record need, and with what parameters?

1. Structure. The numerical choices of the nominal model (mode basis,
   nonlinear terms) are picked by fit first (``ArmFamily`` docstring).
2. Screening. Every effect of the library is tried *alone* on top of the
   current model: one Gauss–Newton step from "absent" (smooth effects:
   p + 1 runs) or its start grid (dead bands, clip levels, mode counts).
3. Fitting. The leaders are fitted fully (bounded least squares on the
   normalised k-step errors, or a bounded scalar search for non-smooth ones).
4. Forward selection. The best candidate is added if it removes a
   significant part of the error: at least ``MIN_GAIN`` of the current cost,
   at least ``MIN_HALF_GAIN`` in *each half* of the record (a spurious
   effect that fits a transient in one half does not help the other), and
   only while the current error is clearly above the noise floor — or, since
   an effect often shows in a few channels while something unexplained
   dominates the others, at least ``CHANNEL_GAIN`` of one channel's error
   where that channel is well above its noise, in both halves. Then
   screening starts again on top of the new model. Bending modes beyond the
   model (``LAST_RESORT``) are added only when nothing else is significant:
   every real beam has them, and where sharp torque changes excite them they
   can dominate the error without changing the physics in the model's band,
   so they are reported after the effects that do.
5. Backward check and a joint refit of everything selected.

An evaluation is one filter-and-predict pass over the record (a few tens of
ms for 20 s at 1 kHz); evaluations are cached and run two at a time (the
compiled kernels release the GIL).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from analysis.signatures import SIGNATURES
from analysis.signatures.base import Context, Signature
from plant.effects import Effect

MIN_GAIN = 0.15        # of the current cost
MIN_HALF_GAIN = 0.05   # in each half of the record
CHANNEL_GAIN = 0.5     # or: half of one channel's error …
CHANNEL_MARGIN = 3.0   # … where that channel is clearly above its noise …
CHANNEL_HALF_GAIN = 0.2  # … in both halves, the total not getting worse
NOISE_MARGIN = 1.6     # the current cost must exceed this × the noise floor
FULL_FITS_FIRST = 4    # leaders fitted fully in the first round
FULL_FITS_LATER = 2
LAST_RESORT = ("extra_mode",)
LAST_RESORT_GAIN = 0.5    # modes beyond the model must remove half the error …
LAST_RESORT_MARGIN = 3.0  # … of an error well above the noise (truncation is not an effect)

Progress = Callable[[float, str], None]


@dataclass
class Fit:
    """One effect fitted on top of a base model."""

    sig: Signature
    vector: np.ndarray
    cost: float
    halves: np.ndarray
    evaluation: object
    vector_sigma: np.ndarray | None = None
    full: bool = False
    params: dict = field(default_factory=dict)

    @property
    def effect(self) -> Effect:
        return Effect(self.sig.id, self.params)


def _key(effects: list[Effect]) -> tuple:
    def norm(v):
        if isinstance(v, (list, tuple)):
            return tuple(round(float(x), 12) for x in v)
        return round(float(v), 12)
    return tuple(sorted((e.id, tuple(sorted((k, norm(v)) for k, v in e.params.items()))) for e in effects))


class Engine:
    """Runs the evaluations of one analysis (cache, threads, progress)."""

    def __init__(self, family, progress: Progress | None = None, workers: int = 2):
        self.family = family
        self.progress = progress or (lambda f, m: None)
        self.pool = ThreadPoolExecutor(max_workers=workers)
        self.cache: dict[tuple, object] = {}
        self.evaluations = 0

    def close(self) -> None:
        self.pool.shutdown(wait=False)

    def evaluate(self, effects: list[Effect], full: bool = False):
        """One model run (cached). Only the nominal model and those asked for ``full`` keep their
        time series; the rest keep costs and the residual (a 20 s record's series are ~5 MB a run)."""
        k = _key(effects)
        ev = self.cache.get(k)
        if ev is None or (full and ev.light):
            ev = self.family.evaluate(list(effects))
            self.evaluations += 1
            self.cache[k] = ev if (full or not effects) else ev.lightened()
        return ev

    def evaluate_many(self, sets: list[list[Effect]]) -> list:
        """Several runs, one after the other (parallelism is per candidate: ``map``)."""
        return [self.evaluate(s) for s in sets]

    def map(self, fn, items) -> list:
        """Apply ``fn`` to candidates in parallel (the kernels release the GIL)."""
        return list(self.pool.map(fn, items))


# --------------------------------------------------------------------------- fitting one effect
def _effects(base: list[Effect], sig: Signature, v: np.ndarray, ctx: Context) -> list[Effect]:
    return [*base, Effect(sig.id, sig.to_params(np.asarray(v, float), ctx))]


def _clip(sig: Signature, v: np.ndarray, ctx: Context) -> np.ndarray:
    lo, hi = sig.bounds(ctx)
    return np.clip(v, lo, hi)


def screen(engine: Engine, base: list[Effect], sig: Signature, ctx: Context, r0: np.ndarray,
           prior: np.ndarray | None = None) -> Fit:
    """A cheap first estimate of one effect on top of ``base``.

    ``prior``: a non-smooth effect's optimum from an earlier round; then only it
    and its neighbours on the start grid are tried (the effect's structure
    does not change with what else is in the model, its best value little).
    """
    if not sig.smooth:
        grid = [_clip(sig, g, ctx) for g in sig.grid(ctx)]
        if prior is not None and len(grid) > 3:
            order = sorted(range(len(grid)), key=lambda i: float(grid[i][0]))
            j = min(order, key=lambda i: abs(float(grid[i][0]) - float(prior[0])))
            pos = order.index(j)
            grid = [np.asarray(prior, float)] + [grid[order[k]] for k in (pos - 1, pos + 1) if 0 <= k < len(order)]
        evs = engine.evaluate_many([_effects(base, sig, g, ctx) for g in grid])
        i = int(np.argmin([e.cost for e in evs]))
        return Fit(sig, grid[i], evs[i].cost, evs[i].cost_halves, evs[i])
    probe = sig.probe(ctx)
    p = probe.size
    reg = getattr(engine.family, "regression", None)
    start = reg([sig.id]).get(sig.id) if reg is not None and not base else None
    vs = []
    for j in range(p):
        v = np.zeros(p)
        v[j] = probe[j]
        vs.append(_clip(sig, v, ctx))
    evs = engine.evaluate_many([_effects(base, sig, v, ctx) for v in vs])
    J = np.column_stack([(e.residual - r0) / max(v[j], 1e-300) for j, (e, v) in enumerate(zip(evs, vs))])
    step, *_ = np.linalg.lstsq(J, -r0, rcond=None)
    v1 = _clip(sig, step, ctx)
    ev = engine.evaluate(_effects(base, sig, v1, ctx))
    # keep the better of the probe and the Gauss–Newton step (the error is not always linear)
    cands = [(ev.cost, v1, ev)] + [(e.cost, v, e) for e, v in zip(evs, vs)]
    if start is not None:
        v2 = _clip(sig, start, ctx)
        e2 = engine.evaluate(_effects(base, sig, v2, ctx))
        cands.append((e2.cost, v2, e2))
    c, v, e = min(cands, key=lambda t: t[0])
    return Fit(sig, v, c, e.cost_halves, e)


def _jacobian(engine, base, sig, ctx, v, r) -> np.ndarray:
    probe = np.abs(sig.probe(ctx))
    lo, hi = sig.bounds(ctx)
    cols, sets, steps = [], [], []
    for j in range(v.size):
        hstep = max(0.05 * abs(v[j]), 0.05 * probe[j], 1e-12)
        w = v.copy()
        w[j] = v[j] + hstep if v[j] + hstep <= hi[j] else v[j] - hstep
        sets.append(_effects(base, sig, w, ctx))
        steps.append(w[j] - v[j])
    for e, s in zip(engine.evaluate_many(sets), steps):
        cols.append((e.residual - r) / s)
    return np.column_stack(cols)


def _tau(residual: np.ndarray, n_channels: int) -> float:
    """Integrated autocorrelation time of the residual (samples), to count independent errors."""
    r = residual.reshape(-1, n_channels)
    taus = []
    for c in range(n_channels):
        x = r[:, c] - r[:, c].mean()
        v = x @ x
        if v <= 0:
            continue
        f = np.fft.rfft(x, 2 * len(x))
        acf = np.fft.irfft(f * np.conj(f))[: len(x)] / v
        cut = np.argmax(acf < 0) if np.any(acf < 0) else len(acf)
        taus.append(max(1.0, 1.0 + 2.0 * acf[1:cut].sum()))
    return float(np.median(taus)) if taus else 1.0


def _secant(engine, base, sig, ctx, fit: Fit, r0: np.ndarray, max_iter: int = 4):
    """Secant Gauss–Newton on a scalar parameter, reusing the screening's runs."""
    lo, hi = sig.bounds(ctx)
    pts = [(0.0, r0)]
    probe = float(np.clip(sig.probe(ctx)[0], lo[0], hi[0]))
    pts.append((probe, engine.evaluate(_effects(base, sig, np.array([probe]), ctx)).residual))
    v = float(fit.vector[0])
    r = fit.evaluation.residual
    if all(abs(v - p[0]) > 1e-15 for p in pts):
        pts.append((v, r))
    J = None
    for _ in range(max_iter):
        # the two points closest to v give the local slope
        near = sorted(pts, key=lambda p: abs(p[0] - v))
        (va, ra), (vb, rb) = near[0], near[1]
        if va == vb:
            break
        J = (ra - rb) / (va - vb)
        jj = float(J @ J)
        if jj <= 0:
            break
        step = -float(J @ ra) / jj
        v_new = float(np.clip(va + step, lo[0], hi[0]))
        if abs(v_new - va) <= 0.005 * max(abs(va), abs(probe)):
            break
        r_new = engine.evaluate(_effects(base, sig, np.array([v_new]), ctx)).residual
        pts.append((v_new, r_new))
        v = v_new
    best_v, best_r = min(pts, key=lambda p: float(p[1] @ p[1]))
    return np.array([best_v]), J


def refine(engine: Engine, base: list[Effect], fit: Fit, ctx: Context, r0: np.ndarray | None = None) -> Fit:
    """Fit one effect fully, starting from its screening estimate."""
    sig = fit.sig
    lo, hi = sig.bounds(ctx)
    J = None
    if sig.vector == ("count",):
        v = fit.vector
    elif not sig.smooth:
        # bracket the best grid point by its neighbours and search in log space
        # (the grids are geometric and the valleys narrow: a resonance must line up)
        grid = sorted(float(g[0]) for g in sig.grid(ctx))
        x0 = float(fit.vector[0])
        i = int(np.argmin([abs(g - x0) for g in grid]))
        a = grid[i - 1] if i > 0 else max(lo[0], 0.5 * grid[0])
        b = grid[i + 1] if i + 1 < len(grid) else min(hi[0], 2.0 * grid[-1])
        a, b = max(a, lo[0], 1e-12), min(b, hi[0])
        f = lambda z: engine.evaluate(_effects(base, sig, np.array([np.exp(z)]), ctx)).cost  # noqa: E731
        res = minimize_scalar(f, bounds=(np.log(a), np.log(b)), method="bounded",
                              options={"xatol": 0.003, "maxiter": 14})
        v = np.array([np.exp(res.x)]) if res.fun <= fit.cost else fit.vector
    elif sig.probe(ctx).size == 1 and r0 is not None:
        v, J = _secant(engine, base, sig, ctx, fit, r0)
        J = None if J is None else J[:, None]
    else:
        scale = np.maximum(np.abs(sig.probe(ctx)), 1e-12)

        def fun(x):
            return engine.evaluate(_effects(base, sig, x, ctx)).residual

        def jac(x):
            return _jacobian(engine, base, sig, ctx, np.asarray(x, float), fun(x))

        x0 = np.clip(fit.vector, lo, hi)
        span = hi - lo
        x0 = np.minimum(np.maximum(x0, lo + 1e-9 * span), hi - 1e-9 * span)
        sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale=scale, method="trf",
                            max_nfev=4, xtol=1e-3, ftol=1e-3)
        v, J = sol.x, sol.jac
    ev = engine.evaluate(_effects(base, sig, v, ctx))
    if ev.cost > fit.cost:
        v, ev = fit.vector, fit.evaluation
    out = Fit(sig, np.asarray(v, float), ev.cost, ev.cost_halves, ev, full=True)
    if sig.vector != ("count",):
        try:
            if J is None:
                J = _jacobian(engine, base, sig, ctx, out.vector, ev.residual)
            ny = len(engine.family.data.outputs)
            s2 = float(np.mean(ev.residual**2)) * _tau(ev.residual, ny)
            cov = s2 * np.linalg.pinv(J.T @ J)
            out.vector_sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except (np.linalg.LinAlgError, ValueError):
            out.vector_sigma = None
    return out


def finalize(fit: Fit, ctx: Context) -> Fit:
    fit.params = fit.sig.to_params(fit.vector, ctx)
    return fit


def significant(cur, new, noise_floor, effect: str | None = None) -> bool:
    """Is ``new`` a significant improvement over ``cur`` (module docstring, step 4)?

    Modes beyond the model (``LAST_RESORT``) must clear a higher bar: an
    assumed-modes model always misses a little root strain that higher modes
    would add (truncation); only a mode that is clearly excited counts.
    """
    last = effect in LAST_RESORT
    floor = float(np.mean(noise_floor))
    if cur.cost > (LAST_RESORT_MARGIN if last else NOISE_MARGIN) * floor:
        gain = (cur.cost - new.cost) / cur.cost
        half = (cur.cost_halves - new.cost_halves) / np.maximum(cur.cost_halves, 1e-300)
        if gain >= (LAST_RESORT_GAIN if last else MIN_GAIN) and np.min(half) >= MIN_HALF_GAIN:
            return True
    if last or new.cost > cur.cost:
        return False
    # "Clearly above its noise" in the cost's own units: a channel's scale is its noise, or 0.1 % of
    # its spread where the noise is smaller (analysis.data: errors below that are irrelevant). The
    # encoder's quantisation floor is ~50× below that scale, and a 0.2 s prediction of θ never gets
    # near it (the rate estimate's error integrates over the horizon): measured against it, a θ
    # already predicted to 0.1 % of its spread looked "far above its noise", and a 7 g tip payload
    # that tuned the predictor was added after a base tilt.
    per = np.broadcast_to(np.asarray(noise_floor, float), cur.cost_channels.shape)
    above = cur.cost_channels > CHANNEL_MARGIN * np.maximum(per, 1.0)
    gain_c = (cur.cost_channels - new.cost_channels) / np.maximum(cur.cost_channels, 1e-300)
    half_c = (cur.halves_channels - new.halves_channels) / np.maximum(cur.halves_channels, 1e-300)
    ok = above & (gain_c >= CHANNEL_GAIN) & (half_c.min(axis=0) >= CHANNEL_HALF_GAIN)
    return bool(ok.any())


def error_reduction(base_cost: float, cost: float) -> float:
    """Fraction of the baseline's RMS normalised error removed (0..1)."""
    return float(min(1.0, max(0.0, 1.0 - math.sqrt(max(cost, 0.0) / base_cost)))) if base_cost > 0 else 0.0


# --------------------------------------------------------------------------- the search
@dataclass
class Discovery:
    baseline: object                 # Evaluation of the nominal model
    candidates: list[Fit]            # each effect alone on the nominal model, best first
    significant_alone: dict[str, bool]
    verdict: list[Fit]               # in the order added (final, jointly refitted values)
    ladder: list[tuple[str, object]]  # ("nominal", ev), (id, ev) …
    final: object
    noise_floor: np.ndarray          # per channel, in cost units
    evaluations: int


def make_context(family, nominal_ev, windows_fn) -> Context:
    return Context(rig=family.rig, data=family.data, family=family, nominal=nominal_ev,
                   windows=windows_fn(family, nominal_ev) if windows_fn else {})


def run(family, engine: Engine, windows_fn=None, signatures: dict[str, Signature] | None = None) -> Discovery:
    sigs = [s for s in (signatures or SIGNATURES).values() if family.kind in s.kinds]
    data = family.data
    noise_floor = (data.sigma / data.scale) ** 2  # per channel
    prog = engine.progress

    base_ev = engine.evaluate([])
    ctx = make_context(family, base_ev, windows_fn)
    prog(0.15, f"screening {len(sigs)} effects")
    first = _screen_round(engine, [], sigs, ctx, base_ev, FULL_FITS_FIRST, 0.15, 0.6)
    alone = {f.sig.id: _finding(base_ev, f, noise_floor, ctx) for f in first}
    priors = {f.sig.id: f.vector for f in first if not f.sig.smooth}

    selected: list[Fit] = []
    ladder = [("nominal", base_ev)]
    cur = base_ev
    best = _pick(first, base_ev, noise_floor, ctx)
    remaining = [s for s in sigs]
    rnd = 1
    selected_next = None
    while best is not None and _finding(cur, best, noise_floor, ctx):
        selected = selected_next if selected_next is not None else _joint_refit(engine, [*selected, best], ctx)
        remaining = [s for s in remaining if s.id != best.sig.id]
        cur = engine.evaluate([f.effect for f in selected], full=True)
        ladder.append((best.sig.id, cur))
        prog(min(0.6 + 0.1 * rnd, 0.9), f"added {best.sig.id}; looking for more")
        if not remaining or len(selected) >= 4:
            break
        ctx_r = make_context(family, cur, windows_fn)
        fits = _screen_round(engine, [f.effect for f in selected], remaining, ctx_r, cur, FULL_FITS_LATER, None, None,
                             priors)
        trials = {}
        for i, f in enumerate(fits):  # effects that explain the same residual must be re-estimated together
            jt = _joint_trial(engine, selected, f.sig, ctx)
            if jt is not None and jt[0].cost < f.cost:
                fits[i] = jt[0]
                trials[f.sig.id] = [*jt[1], jt[0]]
        fits.sort(key=lambda f: f.cost)

        def trial(f: Fit) -> None:
            joint = _joint_refit(engine, trials.get(f.sig.id, [*selected, f]), ctx)
            ev = engine.evaluate([g.effect for g in joint])
            trials[f.sig.id] = joint
            f.cost, f.halves, f.evaluation = ev.cost, ev.cost_halves, ev

        engine.map(trial, fits[:FULL_FITS_LATER])
        fits.sort(key=lambda f: f.cost)
        best = _pick(fits, cur, noise_floor, ctx)
        if best is not None and best.sig.id in trials:
            selected_next = trials[best.sig.id]
        else:
            selected_next = None
        rnd += 1
    selected = _backward(engine, selected, ctx, noise_floor)
    selected = _drop_collapsed(engine, selected, ctx, {f.sig.id: f for f in first})
    # modes beyond the model come after the effects that change the physics in its band: a clearly
    # rung third mode of a finer beam can remove more error than the hub's friction and be added
    # first, but the friction is the finding (the ladder and the verdict follow this order)
    selected = [f for f in selected if f.sig.id not in LAST_RESORT] + [f for f in selected if f.sig.id in LAST_RESORT]
    final = engine.evaluate([f.effect for f in selected], full=True) if selected else base_ev
    # the ladder with the final values: fit after each added effect, nominal first
    ladder = [("nominal", base_ev)]
    acc: list[Effect] = []
    for f in selected:
        acc.append(f.effect)
        ladder.append((f.sig.id, engine.evaluate(list(acc), full=True)))
    return Discovery(base_ev, first, alone, selected, ladder, final, noise_floor, engine.evaluations)


def adopt(engine: Engine, disc: Discovery, sig: Signature, vector: np.ndarray, ctx: Context) -> Discovery:
    """The discovery with one more effect, started at ``vector`` (a lead from elsewhere: the free run).

    The effect is fitted with the verdict's effects on the k-step error (jointly, or alone by
    ``refine``), then the backward check drops whatever it makes redundant (a stand-in the
    forward search took for it) — never the lead itself, which the k-step error cannot judge —
    and the ladder is rebuilt, as at the end of :func:`run`.
    """
    start = _clip(sig, np.asarray(vector, float), ctx)
    ev = engine.evaluate([*[f.effect for f in disc.verdict], Effect(sig.id, sig.to_params(start, ctx))])
    lead = finalize(Fit(sig, start, ev.cost, ev.cost_halves, ev), ctx)
    if disc.verdict:
        selected = _joint_refit(engine, [*disc.verdict, lead], ctx)
    else:
        selected = [finalize(refine(engine, [], lead, ctx, disc.baseline.residual), ctx)]
    selected = _backward(engine, selected, ctx, disc.noise_floor, keep=sig.id)
    selected = [f for f in selected if f.sig.id not in LAST_RESORT] + [f for f in selected if f.sig.id in LAST_RESORT]
    final = engine.evaluate([f.effect for f in selected], full=True)
    ladder = [("nominal", disc.baseline)]
    acc: list[Effect] = []
    for f in selected:
        acc.append(f.effect)
        ladder.append((f.sig.id, engine.evaluate(list(acc), full=True)))
    return Discovery(disc.baseline, disc.candidates, disc.significant_alone, selected, ladder, final,
                     disc.noise_floor, engine.evaluations)


NEGLIGIBLE = 0.02   # of a clearly visible magnitude (each signature's probe)


def _size(f: Fit, ctx, vector=None) -> float:
    """A smooth effect's fitted size in units of its clearly visible magnitude (its probe)."""
    probe = np.maximum(np.abs(f.sig.probe(ctx)), 1e-300)
    return float(np.linalg.norm(np.asarray(f.vector if vector is None else vector, float) / probe))


def negligible(f: Fit, ctx) -> bool:
    """Is a fitted effect too small to be a finding, whatever the error it trims?

    2 % of a clearly visible magnitude: 1 mN m of hub friction, 20 µs of delay, 20 mN m of SCARA
    joint friction, a rigid drive (k > 15 000 N m/rad). A record predicted to 0.1 % of its spread can
    still gain from such a value (a model mismatch of the prediction itself: computed torque on a
    SCARA with nothing hidden gave "joint Coulomb friction 8 mN m").
    """
    return f.sig.smooth and _size(f, ctx) < NEGLIGIBLE


def _finding(cur, f: Fit, noise_floor, ctx) -> bool:
    """Would adding ``f`` to the model ``cur`` be a finding: significant and not negligible?"""
    return significant(cur, f.evaluation, noise_floor, f.sig.id) and not negligible(f, ctx)


def _pick(fits: list[Fit], cur, noise_floor: float, ctx) -> Fit | None:
    """The candidate to add next: the best finding, last-resort effects only if alone."""
    if not fits:
        return None
    sig = [f for f in fits if _finding(cur, f, noise_floor, ctx)]
    physical = [f for f in sig if f.sig.id not in LAST_RESORT]
    if physical:
        return physical[0]
    return sig[0] if sig else fits[0]


def _joint_trial(engine, selected: list[Fit], sig: Signature, ctx) -> tuple[Fit, list[Fit]] | None:
    """Candidate and selected effects re-estimated together by the family's regression, if it has one."""
    reg = getattr(engine.family, "regression", None)
    if reg is None or not sig.smooth or not all(f.sig.smooth for f in selected):
        return None
    est = reg([f.sig.id for f in selected] + [sig.id])
    if sig.id not in est or any(f.sig.id not in est for f in selected):
        return None
    sel = [finalize(Fit(f.sig, _clip(f.sig, est[f.sig.id], ctx), 0.0, np.zeros(2), None, f.vector_sigma, True), ctx)
           for f in selected]
    v = _clip(sig, est[sig.id], ctx)
    ev = engine.evaluate([g.effect for g in sel] + [Effect(sig.id, sig.to_params(v, ctx))])
    for g in sel:
        g.cost, g.halves, g.evaluation = ev.cost, ev.cost_halves, ev
    return finalize(Fit(sig, v, ev.cost, ev.cost_halves, ev), ctx), sel


def _screen_round(engine, base, sigs, ctx, cur, n_full, p0, p1, priors=None) -> list[Fit]:
    priors = priors or {}
    fits = engine.map(lambda s: finalize(screen(engine, base, s, ctx, cur.residual, priors.get(s.id)), ctx), sigs)
    fits.sort(key=lambda f: f.cost)
    done = [0]

    def full(f: Fit) -> Fit:
        f = finalize(refine(engine, base, f, ctx, cur.residual), ctx)
        done[0] += 1
        if p0 is not None:
            engine.progress(p0 + (p1 - p0) * done[0] / n_full, f"fitted {f.sig.id}")
        return f

    out = engine.map(full, fits[:n_full]) + fits[n_full:]
    out.sort(key=lambda f: f.cost)
    return out


def _joint_refit(engine, selected: list[Fit], ctx) -> list[Fit]:
    """Refit the selected effects together.

    Non-smooth effects (dead band, clip level, compliance, mode count) are
    refined one at a time with the others held; then all smooth parameters are
    fitted jointly by bounded least squares — effects that explain the same
    residual (Coulomb friction on the quill and a payload's weight, viscous
    friction and damping) must move together, or the first one in keeps what
    belongs to the second.
    """
    if len(selected) < 2:
        return selected
    out = list(selected)
    for i, f in enumerate(out):
        if f.sig.smooth:
            continue
        others = [g.effect for j, g in enumerate(out) if j != i]
        out[i] = finalize(refine(engine, others, _refit_start(engine, others, f), ctx,
                                 engine.evaluate(others).residual), ctx)
    smooth = [i for i, f in enumerate(out) if f.sig.smooth]
    if not smooth:
        return out
    fixed = [f.effect for i, f in enumerate(out) if i not in smooth]
    sizes = [out[i].vector.size for i in smooth]
    cuts = np.cumsum([0] + sizes)
    lo = np.concatenate([out[i].sig.bounds(ctx)[0] for i in smooth])
    hi = np.concatenate([out[i].sig.bounds(ctx)[1] for i in smooth])
    scale = np.concatenate([np.maximum(np.abs(out[i].sig.probe(ctx)), 1e-12) for i in smooth])

    def effects(x):
        return fixed + [Effect(out[i].sig.id, out[i].sig.to_params(x[cuts[k]:cuts[k + 1]], ctx))
                        for k, i in enumerate(smooth)]

    def fun(x):
        return engine.evaluate(effects(x)).residual

    def jac(x):
        r = fun(x)
        cols = []
        for j in range(x.size):
            hstep = max(0.05 * abs(x[j]), 0.05 * scale[j], 1e-12)
            w = x.copy()
            w[j] = x[j] + hstep if x[j] + hstep <= hi[j] else x[j] - hstep
            cols.append((engine.evaluate(effects(w)).residual - r) / (w[j] - x[j]))
        return np.column_stack(cols)

    x0 = np.concatenate([out[i].vector for i in smooth])
    reg = getattr(engine.family, "regression", None)
    if reg is not None:
        est = reg([out[i].sig.id for i in smooth])
        if all(out[i].sig.id in est for i in smooth):
            xr = np.concatenate([est[out[i].sig.id] for i in smooth])
            if engine.evaluate(effects(np.clip(xr, lo, hi))).cost < engine.evaluate(effects(x0)).cost:
                x0 = xr
    span = hi - lo
    x0 = np.minimum(np.maximum(np.clip(x0, lo, hi), lo + 1e-9 * span), hi - 1e-9 * span)
    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale=scale, method="trf", max_nfev=4,
                        xtol=1e-3, ftol=1e-3)
    ev = engine.evaluate(effects(sol.x))
    if ev.cost > engine.evaluate(effects(x0)).cost:
        return out
    ny = len(engine.family.data.outputs)
    try:
        cov = float(np.mean(ev.residual**2)) * _tau(ev.residual, ny) * np.linalg.pinv(sol.jac.T @ sol.jac)
        sig_all = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except (np.linalg.LinAlgError, ValueError):
        sig_all = None
    for k, i in enumerate(smooth):
        f = out[i]
        v = sol.x[cuts[k]:cuts[k + 1]]
        out[i] = finalize(Fit(f.sig, v, ev.cost, ev.cost_halves, ev,
                              None if sig_all is None else sig_all[cuts[k]:cuts[k + 1]], True), ctx)
    return out


def _refit(engine, rest: list[Fit], ctx) -> list[Fit]:
    """The remaining effects refitted (jointly, or the one alone) once another is dropped."""
    if len(rest) > 1:
        return _joint_refit(engine, rest, ctx)
    # a local least-squares step from the joint value (not the secant from "absent": the
    # nominal residual may be far from this valley)
    return [finalize(refine(engine, [], _refit_start(engine, [], rest[0]), ctx, None), ctx)]


def _backward(engine, selected: list[Fit], ctx, noise_floor, keep: str | None = None) -> list[Fit]:
    """Drop any selected effect the others, refitted without it, make redundant.

    Forward selection can take an effect that mimics a later one (a dead band
    with its stiff mesh looks like a compliant drive): once the later one is in,
    the first may no longer be needed. ``keep``: an effect never dropped (a lead
    the k-step error cannot judge: :func:`adopt`).
    """
    changed = True
    while changed and len(selected) > 1:
        changed = False
        full = engine.evaluate([f.effect for f in selected])
        for i, f in enumerate(selected):
            if f.sig.id == keep:
                continue
            rest = [g for j, g in enumerate(selected) if j != i]
            rest = _refit(engine, rest, ctx)
            without = engine.evaluate([g.effect for g in rest])
            if not significant(without, full, noise_floor, f.sig.id):
                selected = rest
                changed = True
                break
    return selected


COLLAPSED_OF_ALONE = 0.05  # a joint value below 5 % of the effect's value alone …
COLLAPSED_OF_PROBE = 0.1   # … and below 10 % of a clearly visible magnitude


def _drop_collapsed(engine, selected: list[Fit], ctx, alone: dict[str, Fit]) -> list[Fit]:
    """Drop an effect whose jointly fitted size collapsed once the others came in.

    Forward selection can take a stand-in first (an amplifier lag of 6.8 ms for a sensor delay of
    7 ms); refitted with the real one it shrinks to nothing (44 µs), yet may still trim a sub-sample
    mismatch of a record far above its noise and survive the backward pass. An effect at under 5 %
    of its own value alone and under 10 % of a clearly visible size is not a finding.
    """
    while len(selected) > 1:
        for i, f in enumerate(selected):
            a = alone.get(f.sig.id)
            if not f.sig.smooth or a is None:
                continue
            size = _size(f, ctx)
            if size < COLLAPSED_OF_PROBE and size < COLLAPSED_OF_ALONE * _size(f, ctx, a.vector):
                selected = _refit(engine, [g for j, g in enumerate(selected) if j != i], ctx)
                break
        else:
            break
    return selected


def _refit_start(engine, base: list[Effect], f: Fit) -> Fit:
    ev = engine.evaluate([*base, f.effect])
    return Fit(f.sig, f.vector, ev.cost, ev.cost_halves, ev, f.vector_sigma, f.full, f.params)
