// Analysis page for a session (issue 8): where the model fails and what it is missing.
// An analysis job runs on the server (progress bar); its result ranks the candidate
// effects with their explanations and fitted values. A switch per effect re-simulates
// the model on the session (POST /simulate, ~0.1 s) and redraws: the measured-vs-model
// curves with the failure windows shaded, the residuals against their confidence bands,
// the fit % and the error ladder (fit after each added effect, nominal first). The 3D
// view plays the chosen model as a ghost beside the measured arm. From a candidate, the
// guided experiment that exposes it runs with one click. Flexible-arm sessions also get
// the mode-shape check. Every panel's message comes from the server's one judgement (issue 16,
// components/verdict.js): the analysis's for the model it found, the server's of the choice otherwise.
//
//   #/analysis/<session>            the newest stored analysis, or a new one
//   #/analysis/<session>?job=<id>   follow that job (live monitor, guided run)

import { h, showError, clearError, progressBar } from '../components/feedback.js';
import { analysisJob, setGhost, simulateEffects, startAnalysis } from '../api.js';
import { ModelCurves } from '../components/curves.js';
import { ResidualPanel } from '../components/residuals.js';
import { Ladder } from '../components/ladder.js';
import { GuidedRunner } from '../components/guided.js';
import { ModeShapePanel } from '../components/modeshapes.js';
import { View3D } from '../components/view3d.js';
import { channel, describeParam, effectName, paramInfo, pct } from '../components/physics.js';
import { Playback } from '../components/playback.js';
import { DAMPING_RELATION, explainText, term } from '../components/glossary.js';
import { TimeLink } from '../components/plot.js';
import { gapWindows, lossLine } from '../components/integrity.js';
import { currentRole } from '../components/roles.js';
import { FreeRunPanel, fromResult, residualsClean, sameModel, startupSentence, verdictSentence } from '../components/verdict.js';
import { UserEffectPanel } from '../components/usereffect.js';

export const title = 'Analysis';
const POLL_MS = 500;
const GHOST_DEBOUNCE_MS = 400;
const INPUTS = { flexible_arm: ['torque'], scara: ['tau1', 'tau2', 'f3'] };

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx @param {string[]} params @param {URLSearchParams} query */
export function mount(root, ctx, params, query) {
  const page = new AnalysisPage(root, ctx, params[0], query);
  page.init();
  window.armlab.analysis = page;
  return { unmount: () => { page.destroy(); if (window.armlab.analysis === page) delete window.armlab.analysis; } };
}

class AnalysisPage {
  constructor(root, ctx, sid, query) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.sid = sid;
    this.jobId = query.get('job');
    this.job = null;
    this.result = null;
    this.sim = null;
    this.choice = [];              // effect ids switched on, in the order they were added
    this.params = {};              // effect id → the parameters it is simulated with
    this.fits = new Map();         // JSON of an effect list → {fit_percent, cost}
    this.seq = 0;
    this.simMs = null;
    this.progressSeen = [];
    this.timers = [];
    this.closed = false;

    this.meta = h('dl', { class: 'meta' });
    this.analyseBtn = h('button', { type: 'button', id: 'analyse', class: 'primary' }, 'Analyse');
    this.state = h('p', { id: 'analysis-state', class: 'state', role: 'status', 'aria-live': 'polite' }, 'loading the session …');
    this.err = h('p', { id: 'analysis-error', class: 'error-text', role: 'alert' });
    this.bars = h('div', { id: 'analysis-progress' });
    root.append(h('section', { class: 'panel', 'aria-labelledby': 'an-h' },
      h('h2', { id: 'an-h' }, `Analysis of session ${sid.slice(0, 8)}`),
      h('p', { class: 'help' }, 'Compare the model with the measurements, see where it fails, switch on the physical effect it is missing and watch the error fall.'),
      this.meta,
      h('div', { class: 'row an-links' }, this.analyseBtn,
        h('a', { class: 'button', href: `#/replay/${sid}` }, 'Replay the session'),
        h('a', { class: 'button', href: '#/sessions' }, 'All sessions')),
      this.bars, this.state, this.err));
    this.body = h('div', { class: 'analysis', hidden: true });
    root.append(this.body);
    this.analyseBtn.addEventListener('click', () => this.start(this.userFile));
  }

  async init() {
    try {
      this.info = await this.api.get(`/api/sessions/${this.sid}`);
    } catch (e) { showError(this.err, e); this.state.textContent = 'Cannot analyse this session.'; return; }
    const s = this.info;
    const items = [['rig', `${s.rig} (${s.rig_kind === 'scara' ? 'SCARA' : 'flexible arm'})`], ['kind', s.kind],
      ['controller', s.controller ?? '–'], ['duration', `${(s.duration ?? 0).toFixed(2)} s`], ['samples', s.n_samples],
      ['end', s.end_reason ?? 'recording …']];
    this.meta.replaceChildren(...items.flatMap(([k, v]) => [h('dt', {}, k), h('dd', {}, String(v))]));
    this.meta.after(lossLine(s, 'analysis-integrity'));
    const stored = (s.analyses || []).at(-1);
    if (this.jobId) this.follow(this.jobId);
    else if (stored?.result) {
      this.state.textContent = `Stored analysis of ${new Date(stored.created_at).toLocaleString()}. Press Analyse again for a fresh one.`;
      this.analyseBtn.textContent = 'Analyse again';
      this.show(stored.result);
    } else this.start();
  }

  // ------------------------------------------------------------------ the job
  /** @param {string} [effects] a user effect file (spec §3.2) to fit beside the library */
  async start(effects) {
    clearError(this.err);
    this.analyseBtn.disabled = true;
    try {
      const job = await startAnalysis(this.api, this.sid, effects);
      history.replaceState(null, '', `#/analysis/${this.sid}?job=${job.id}`);
      this.follow(job.id, job);
    } catch (e) {
      showError(this.err, e);
      this.analyseBtn.disabled = false;
    }
  }

  follow(jobId, first) {
    this.jobId = jobId;
    this.analyseBtn.disabled = true;
    this.bars.replaceChildren();
    this.bar = progressBar(this.bars, 'analysis');
    this.bar.set(first?.progress ?? 0, 'waiting for a worker …');
    const tick = async () => {
      if (this.closed) return;
      try {
        const job = await analysisJob(this.api, jobId);
        this.job = job;
        this.progressSeen.push(job.progress);
        if (job.state === 'done') {
          this.bar.done('analysis done');
          this.analyseBtn.disabled = false;
          this.analyseBtn.textContent = 'Analyse again';
          this.state.textContent = `Analysed in ${job.result.elapsed_s.toFixed(1)} s (${job.result.evaluations} model runs).`;
          this.show(job.result);
          return;
        }
        if (job.state === 'failed') {
          this.bar.fail();
          this.analyseBtn.disabled = false;
          this.state.textContent = job.message;
          showError(this.err, new Error(job.error ?? 'the analysis failed'));
          return;
        }
        this.bar.set(job.progress, `${job.state === 'queued' ? 'queued' : 'analysing'}: ${job.message} (${Math.round(100 * job.progress)} %)`);
        this.state.textContent = job.state === 'queued' ? 'Waiting for the analysis worker …' : 'The server is analysing the session …';
      } catch (e) {
        this.bar.fail();
        this.analyseBtn.disabled = false;
        showError(this.err, e);
        return;
      }
      this.timers.push(setTimeout(tick, POLL_MS));
    };
    tick();
  }

  // ------------------------------------------------------------------ the result
  show(result) {
    this.result = result;
    this.verdict = fromResult(result);  // the analysis's one judgement of the model it found
    this.judgement = null;              // the judgement of the model shown (the switches)
    this.choice = [];
    this.params = Object.fromEntries(result.candidates.map((c) => [c.effect, c.params]));
    this.fits = new Map();
    this.destroyBody();
    const kind = this.info.rig_kind;
    this.channels = Object.keys(result.baseline.channels);

    this.fitNow = h('p', { class: 'fit-now', id: 'fit-now', 'aria-live': 'polite' }, '…');
    this.fitNote = h('p', { class: 'muted', id: 'fit-note' });
    this.modelVerdict = h('p', { id: 'model-verdict', 'aria-live': 'polite' });
    this.fitTable = h('div', { id: 'fit-table' });
    this.laddersBox = h('div', { class: 'ladders', 'aria-labelledby': 'ladder-h' },
      h('h3', { id: 'ladder-h' }, 'The error ladder'),
      h('p', { class: 'help' }, 'Fit after each effect you add, nominal first.'));
    const summary = h('section', { class: 'panel', 'aria-labelledby': 'sum-h' },
      h('h2', { id: 'sum-h' }, 'What the analysis found'),
      h('div', { class: 'summary-grid' },
        h('div', {}, h('p', { class: 'muted' }, 'Fit of the model you have switched on'), this.fitNow, this.fitNote, this.modelVerdict),
        h('div', {}, ...this.verdictText(result)),
        this.laddersBox),
      this.fitTable,
      h('p', { class: 'help', id: 'fit-help' }, term('nrmse', 'Fit %'), ` = 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖) of the model's ${result.model.metric}, as MATLAB's compare; 100 % predicts every sample. `,
        'Nominal model: ', ...explainText(result.model.nominal ?? result.rig), '.'));

    this.switchErr = h('p', { id: 'switch-error', class: 'error-text', role: 'alert' });
    this.candList = h('ol', { class: 'candidates', id: 'candidates' });
    this.otherList = h('ol', { class: 'candidates', id: 'candidates-other' });
    const sig = result.candidates.filter((c) => c.significant);
    const other = result.candidates.filter((c) => !c.significant);
    this.cards = new Map();
    const applyBtn = h('button', { type: 'button', id: 'apply-verdict' }, 'Switch on what the analysis found');
    const resetBtn = h('button', { type: 'button', id: 'reset-model' }, 'Back to the nominal model');
    applyBtn.disabled = !result.verdict.length;
    applyBtn.addEventListener('click', () => this.applyVerdict());
    resetBtn.addEventListener('click', () => this.setChoice([]));
    const cands = h('section', { class: 'panel', 'aria-labelledby': 'cand-h' },
      h('h2', { id: 'cand-h' }, 'Suspects, most likely first'),
      h('p', { class: 'help' }, 'Each effect was fitted to this record on its own; the effects found carry their joint fit (the verdict’s model), their value alone beside it. Switch one on to add it to the model: the curves, the residuals, the fit and the ladder follow.'),
      h('div', { class: 'row' }, applyBtn, resetBtn), this.switchErr,
      this.candList,
      other.length ? h('details', { class: 'other-candidates' },
        h('summary', {}, `${other.length} more effect${other.length > 1 ? 's' : ''} tried, none significant on its own`), this.otherList) : null);
    sig.forEach((c, i) => this.candList.append(this.card(c, i + 1)));
    other.forEach((c, i) => this.otherList.append(this.card(c, sig.length + i + 1)));
    if (!result.candidates.length) this.candList.append(h('li', { class: 'muted' }, 'No candidate effects for this rig.'));

    this.ladder = new Ladder(this.laddersBox, { id: 'ladder', caption: 'Your model' });
    this.found = new Ladder(this.laddersBox, { id: 'ladder-found', caption: 'What the analysis added, in its order' });
    this.found.set(result.ladder || [], this.verdict);

    this.curvesBox = h('section', { class: 'panel', 'aria-labelledby': 'curves-h' },
      h('h2', { id: 'curves-h' }, 'Measured against the model'),
      h('p', { class: 'help' }, `Blue: measured; grey dashed: the nominal model; orange: your model (its ${result.model.horizon_s.toFixed(2)} s-ahead prediction). `
        + 'Shaded red: where your model\'s error leaves the noise band, with how far. The green line is the moment the 3D view shows.'));
    this.failText = h('p', { id: 'failures', class: 'failures' });
    this.curvesBox.append(this.failText);
    // one time axis for the curves, the residual in time and the 3D view: zoom and cursor shared
    this.link = new TimeLink();
    this.curves = new ModelCurves(this.curvesBox, this.channels, this.link, gapWindows(this.info));

    const freeBox = h('section', { class: 'panel', 'aria-labelledby': 'free-h' },
      h('h2', { id: 'free-h' }, 'The free run'),
      h('p', { class: 'help' }, 'Your model run open loop on the measured input from the judged start, its initial state and the analysis\'s fitted values re-estimated on it (as MATLAB\'s compare with an infinite horizon). '
        + 'A slow effect the short prediction hides shows here. Orange: the free run; blue: measured; shaded red: where it leaves the noise band.'));
    this.freeRun = new FreeRunPanel(freeBox, this.channels, this.link);

    const resBox = h('section', { class: 'panel', 'aria-labelledby': 'res-h' },
      h('h2', { id: 'res-h' }, 'What is left: the residuals'),
      h('p', { class: 'help' }, 'If the model lacked nothing, the error would be sensor noise: inside the green band in time, flat in frequency, uncorrelated with itself (beyond lag 0) and with the input.'));
    this.residuals = new ResidualPanel(resBox, this.channels, INPUTS[kind] ?? [], this.info.rate_hz, this.link);

    const view = h('div', { class: 'analysis-3d' });
    this.view3d = new View3D(view, this.ctx, { caption: '3D view: measured arm, translucent: your model' });
    this.playback = new Playback(view, (t, speed, paused, now) => this.playAt(t, speed, paused, now));
    this.view3d.el.insertBefore(this.playback.el, this.view3d.frame);
    // a cursor put on a plot (click, arrow keys) moves the playback, hence the 3D ghost
    this.link.on((what, t, src) => {
      if (what === 'cursor' && src !== 'playback' && t != null) {
        if (!this.playback.paused) this.playback.pause();
        this.playback.seek(t, true);
      }
    });

    const side = h('aside', { class: 'analysis-side', 'aria-label': 'suspects and guided experiments' });
    const main = h('div', { class: 'analysis-main' }, this.curvesBox, freeBox, resBox, view);
    this.body.replaceChildren(summary, h('div', { class: 'analysis-work' }, side, main));
    this.userEffect = new UserEffectPanel(h('div'), { api: this.api, sid: this.sid, rig: this.info.rig, kind, result,
      draft: this.userDraft, onFit: (toml, draft) => { this.userDraft = draft; this.userFile = toml; this.start(toml); } });
    summary.after(this.userEffect.el);
    this.guided = new GuidedRunner(side, this.ctx, this.info.rig,
      (effect) => this.result?.candidates.find((c) => c.effect === effect)?.params ?? null);
    side.append(cands);
    this.guided.init().then(() => {
      for (const [effect, card] of this.cards) card.querySelector('.cand-guided').replaceChildren(this.guided.offer(effect));
    }).catch((e) => showError(this.guided.status, e));
    if (kind === 'flexible_arm') {
      this.modeshapes = new ModeShapePanel(this.body, this.ctx, this.info.rig);
      this.modeshapes.init();
    }
    this.body.hidden = false;
    this.resimulate();
  }

  /** The headline: what the analysis found and its one judgement (`judgement`), in words. */
  verdictText(r) {
    const j = this.verdict;
    const out = [];
    if (r.verdict.length) {
      out.push(h('p', { id: 'verdict' }, 'The analysis suggests adding: ',
        ...r.effects.flatMap((e, i) => [i ? ', then ' : '', h('strong', {}, effectName(e.effect)),
          ` (${Object.entries(e.params).map(([p, v]) => describeParam(e.effect, p, v, e.uncertainty?.[p])).join(', ')})`]),
        '. Switch it on below and watch the error fall.'));
    } else {
      out.push(h('p', { id: 'verdict' }, j.explained ? 'The nominal model already explains this record within its noise: nothing is missing.'
        : 'No effect of the library removes a significant part of the error.'));
    }
    const who = r.verdict.length ? 'With these the model' : 'The nominal model';
    out.push(h('p', { id: 'verdict-state', class: j.explained ? 'ok-text' : 'warning',
      dataset: { explained: String(j.explained), reasons: j.reasons.join(' ') } }, verdictSentence(j, who)));
    if (!j.explained && r.unexplained) out.push(h('p', { class: 'warning', id: 'unexplained' }, r.unexplained.text ?? r.unexplained));
    const lead = r.judgement?.free_run_lead;
    if (lead) {
      out.push(h('p', { class: 'help', id: 'free-run-lead' }, `The free run pointed to ${effectName(lead.effect)}; `
        + (lead.adopted ? 'it was fitted with the others and kept: its free run is within the noise.'
          : 'fitted with the others it did not bring the free run within the noise, so it was not kept.')));
    }
    if (j.startup) out.push(h('p', { class: 'help', id: 'verdict-startup' }, startupSentence(j)));
    const span = r.span ?? r.notes?.span;
    if (span) out.push(h('p', { class: 'help' }, `Analysed from ${span.from_s.toFixed(2)} s to ${span.to_s.toFixed(2)} s: ${span.reason}.`));
    return out;
  }

  /** One candidate: rank, name, switch, how much it explains, fitted values, explanation, guided run. */
  card(c, rank) {
    const id = `sw-${c.effect}`;
    const sw = h('input', { type: 'checkbox', role: 'switch', id, name: c.effect, 'aria-describedby': `${id}-err` });
    const err = h('p', { class: 'error-text', role: 'alert', id: `${id}-err` });
    sw.addEventListener('change', () => this.toggle(c.effect, sw.checked, err));
    const paramInputs = Object.entries(c.params).map(([p, v]) => {
      const info = paramInfo(c.effect, p);
      const pid = `${id}-${p}`;
      const input = h('input', { id: pid, name: p, type: Array.isArray(v) ? 'text' : 'number', step: 'any',
        value: Array.isArray(v) ? v.map((x) => Number(x.toPrecision(4))).join(', ') : Number(v.toPrecision(6)),
        'aria-describedby': `${id}-err` });
      input.addEventListener('change', () => this.editParam(c.effect, p, input, err));
      return [h('label', { for: pid }, info.symbol), input, h('span', { class: 'unit' }, info.unit || '–')];
    });
    const share = Math.max(0, Math.min(1, c.error_reduction));
    const inVerdict = this.result.verdict.includes(c.effect);
    const li = h('li', { class: `candidate${c.significant ? ' significant' : ''}`, dataset: { effect: c.effect, rank } },
      h('div', { class: 'cand-head' },
        h('span', { class: 'cand-rank', 'aria-hidden': 'true' }, String(rank)),
        h('h3', {}, effectName(c.effect), ' ', h('code', {}, c.effect)),
        inVerdict ? h('span', { class: 'badge found' }, 'found') : null,
        h('span', { class: c.significant ? 'badge sig' : 'badge' }, c.significant ? 'significant' : 'not significant'),
        h('label', { class: 'switch', for: id }, sw, h('span', {}, 'in the model'))),
      h('div', { class: 'cand-share' },
        h('span', { class: 'share-track', 'aria-hidden': 'true' }, h('span', { class: 'share-bar', style: `width: ${(100 * share).toFixed(1)}%` })),
        h('span', {}, `removes ${Math.round(100 * c.error_reduction)} % of the prediction error on its own`)),
      h('p', { class: 'cand-fitted' }, 'Fitted: ',
        Object.entries(c.params).map(([p, v]) => describeParam(c.effect, p, v, c.uncertainty?.[p])).join(', '),
        h('span', { class: 'muted' }, ` (${c.fitted === 'full' ? 'full fit, ± one standard deviation' : c.fitted}). ${capital(c.physics)}.`)),
      c.solo_params ? h('p', { class: 'cand-solo', dataset: { joint: JSON.stringify(c.params), solo: JSON.stringify(c.solo_params) } },
        'Fitted with the other effects found (the verdict\'s joint fit, what the switch uses): ',
        Object.entries(c.params).map(([p, v]) => describeParam(c.effect, p, v, c.uncertainty?.[p])).join(', '),
        '; fitted alone: ',
        Object.entries(c.solo_params).map(([p, v]) => describeParam(c.effect, p, v, c.solo_uncertainty?.[p])).join(', '), '.') : null,
      h('p', { class: 'cand-explanation' }, c.explanation),
      c.effect === 'modal_damping' ? h('p', { class: 'help damping-relation' }, term('zeta', 'ζ'), ' ', DAMPING_RELATION) : null,
      h('details', { class: 'cand-params' }, h('summary', {}, 'Try other values (spec §3 units)'),
        h('div', { class: 'grid3' }, ...paramInputs.flat())),
      err,
      h('div', { class: 'cand-guided' }));
    this.cards.set(c.effect, li);
    return li;
  }

  // ------------------------------------------------------------------ the switches
  effectsFor(ids) { return ids.map((e) => ({ effect: e, params: this.params[e] })); }

  toggle(effect, on, err) {
    clearError(err);
    const before = [...this.choice];
    this.choice = this.choice.filter((e) => e !== effect);
    if (on) this.choice.push(effect);
    this.resimulate({ err, undo: () => { this.choice = before; this.syncSwitches(); } });
  }

  setChoice(ids) {
    clearError(this.switchErr);
    const before = [...this.choice];
    this.choice = ids.filter((e) => this.params[e]);
    this.syncSwitches();
    this.resimulate({ err: this.switchErr, undo: () => { this.choice = before; this.syncSwitches(); } });
  }

  /** "Switch on what the analysis found": its effects, in its order, at the joint fit's values. */
  applyVerdict() {
    for (const e of this.result.effects) {
      this.params[e.effect] = e.params;
      const card = this.cards.get(e.effect);
      for (const [p, v] of Object.entries(e.params)) {
        const input = card?.querySelector(`#${CSS.escape(`sw-${e.effect}-${p}`)}`);   // user:NAME ids hold a colon
        if (input) input.value = Array.isArray(v) ? v.map((x) => Number(x.toPrecision(4))).join(', ') : Number(v.toPrecision(6));
      }
    }
    this.setChoice(this.result.effects.map((e) => e.effect));
  }

  /** The judgement of the model shown: the analysis's own when the switches show its model, else the server's of the choice. */
  judgementFor(effects, r) {
    if (sameModel(effects, this.result.effects)) return this.verdict;
    return r.judgement ?? { explained: null, reasons: [], failures: r.failures, residuals: r.series?.correlations?.summary ?? {}, free_run: {} };
  }

  syncSwitches() {
    for (const [effect, card] of this.cards) {
      card.querySelector('input[role=switch]').checked = this.choice.includes(effect);
      card.classList.toggle('on', this.choice.includes(effect));
    }
  }

  editParam(effect, p, input, err) {
    clearError(err, this.cards.get(effect));
    const old = this.params[effect];
    const raw = input.value.trim();
    const v = Array.isArray(old[p]) ? raw.split(/[,\s]+/).filter(Boolean).map(Number) : Number(raw);
    this.params[effect] = { ...old, [p]: v };
    if (!this.choice.includes(effect)) {      // a new value for an effect that is off: switch it on to see it
      this.choice.push(effect);
      this.syncSwitches();
    }
    this.resimulate({ err, input, undo: () => { this.params[effect] = old; } });
  }

  /**
   * Simulate the chosen effects and redraw everything; a refusal is shown beside the control that acted.
   * @param {{err?: HTMLElement, input?: HTMLElement, undo?: () => void}} [actor]
   */
  async resimulate(actor = {}) {
    const seq = ++this.seq;
    this.abort?.abort();
    this.abort = new AbortController();
    const effects = this.effectsFor(this.choice);
    const t0 = performance.now();
    this.syncSwitches();
    this.fitNote.textContent = 'simulating …';
    let r;
    try {
      r = await simulateEffects(this.api, this.sid, effects, this.abort.signal, this.result.user_effects?.toml);
    } catch (e) {
      if (e.name === 'AbortError' || seq !== this.seq) return;
      actor.undo?.();
      this.syncSwitches();
      showError(actor.err ?? this.switchErr, e);
      if (actor.input) { actor.input.setAttribute('aria-invalid', 'true'); }
      this.fitNote.textContent = '';
      if (this.sim) this.renderFit(this.sim);
      return;
    }
    if (seq !== this.seq || this.closed) return;
    this.sim = r;
    this.fits.set(JSON.stringify(effects), { fit_percent: r.fit_percent, cost: r.cost });
    this.fits.set(JSON.stringify([]), { fit_percent: r.baseline_fit_percent, cost: r.baseline_cost });
    const j = this.judgementFor(effects, r);
    this.judgement = j;
    this.curves.update(r.series, j.failures, r.channels);
    this.freeRun.update(r.series, j);
    this.residuals.update(r.series, this.result.model.noise_std, j);
    this.renderFit(r);
    this.renderFailures(j.failures);
    this.renderModelVerdict(j, effects);
    this.drawn = seq;                   // every panel shows the judgement of this choice
    this.renderLadder();
    this.simMs = performance.now() - t0;
    this.fitNote.textContent = `nominal ${pct(r.baseline_fit_percent)}; ${Math.round(100 * r.error_reduction)} % of the nominal model's error removed. Re-simulated in ${Math.round(this.simMs)} ms.`;
    if (!this.playback.started) this.playback.setRange(r.series.t[0], r.series.t[r.series.t.length - 1]);
    this.scheduleGhost(effects);
    this.fillLadder();
  }

  renderFit(r) {
    this.fitNow.textContent = pct(r.fit_percent);
    this.fitNow.dataset.fit = String(r.fit_percent);
    const base = this.result.baseline.channels;
    const fin = this.result.final.channels;
    const head = ['', ...this.channels.map((c) => `${channel(c).symbol} (${channel(c).name})`)];
    const row = (name, chans) => h('tr', {}, h('th', { scope: 'row' }, name),
      ...this.channels.map((c) => h('td', {}, pct(chans[c]?.fit_percent))));
    this.fitTable.replaceChildren(h('table', { class: 'metrics fit-table' },
      h('caption', { class: 'muted' }, 'Fit per channel'),
      h('thead', {}, h('tr', {}, ...head.map((x) => h('th', { scope: 'col' }, x)))),
      h('tbody', {}, row('nominal model', base), row('your model', r.channels),
        row(`the analysis's model${this.result.verdict.length ? '' : ' (nominal)'}`, fin))));
  }

  renderFailures(ws) {
    if (!ws.length) {
      this.failText.textContent = `Your model's ${this.result.model.horizon_s.toFixed(2)} s-ahead prediction stays within the noise band everywhere: no failure windows.`;
      this.failText.dataset.count = '0';
      return;
    }
    const words = ws.slice(0, 4).map((w) => `${w.t0.toFixed(2)}–${w.t1.toFixed(2)} s (${w.channels.map((c) => channel(c).symbol).join(', ')}; ${Math.round(w.peak_ratio)}× the noise)`);
    this.failText.textContent = `Your model's prediction fails in ${ws.length} window${ws.length > 1 ? 's' : ''}: ${words.join('; ')}${ws.length > 4 ? ' …' : ''}.`;
    this.failText.dataset.count = String(ws.length);
  }

  renderModelVerdict(j, effects) {
    const which = sameModel(effects, this.result.effects) ? ' (the analysis\'s model)' : '';
    this.modelVerdict.className = j.explained ? 'ok-text' : 'warning';
    this.modelVerdict.textContent = j.explained == null ? '' : verdictSentence(j, `Your model${which}`);
    this.modelVerdict.dataset.explained = String(j.explained);
    this.modelVerdict.dataset.reasons = (j.reasons ?? []).join(' ');
  }

  /** The ladder of the current choice: nominal, then each effect added in turn. */
  rungs() {
    return [[], ...this.choice.map((_, i) => this.choice.slice(0, i + 1))].map((ids) => {
      const f = this.fits.get(JSON.stringify(this.effectsFor(ids)));
      return { step: ids.length ? ids[ids.length - 1] : 'nominal', fit_percent: f?.fit_percent ?? null, cost: f?.cost };
    });
  }

  renderLadder() { this.ladder.set(this.rungs()); }

  /** Simulate the ladder's missing rungs (an effect switched off in the middle changes those after it). */
  async fillLadder() {
    const seq = this.seq;
    for (let i = 1; i < this.choice.length; i++) {
      const effects = this.effectsFor(this.choice.slice(0, i));
      const key = JSON.stringify(effects);
      if (this.fits.has(key)) continue;
      try {
        const r = await simulateEffects(this.api, this.sid, effects, undefined, this.result.user_effects?.toml);
        this.fits.set(key, { fit_percent: r.fit_percent, cost: r.cost });
      } catch { return; }
      if (seq !== this.seq || this.closed) return;
      this.renderLadder();
    }
  }

  // ------------------------------------------------------------------ the ghost in the 3D view
  scheduleGhost(effects) {
    clearTimeout(this._ghostTimer);
    // the 3D view is one scene for everyone following the session: only the operator sets its ghost
    if (currentRole() === 'viewer') {
      if (this.view3d?.err) this.view3d.err.textContent = 'The 3D ghost is shared by everyone watching, so only the operator sets it; '
        + 'the curves above show the model you chose.';
      return;
    }
    this._ghostTimer = setTimeout(async () => {
      try {
        this.ghost = await setGhost(this.api, this.sid, effects, this.result.user_effects?.toml);
        this.playAt(this.playback.t, this.playback.speed, this.playback.paused, true);
      } catch (e) { showError(this.view3d.err, e); }
    }, GHOST_DEBOUNCE_MS);
  }

  playAt(t, speed, paused, now) {
    this.curves?.setPlayhead(t);
    this.view3d?.follow(this.sid, t, speed, paused, now);
  }

  // ------------------------------------------------------------------ for the tests
  snapshot() {
    return {
      job: this.job ? { state: this.job.state, progress: this.job.progress } : null,
      progressSeen: this.progressSeen,
      top: this.result?.candidates[0]?.effect ?? null,
      verdict: this.result?.verdict ?? null,
      explained: this.verdict?.explained ?? null,
      shown: this.judgement ? { explained: this.judgement.explained, reasons: this.judgement.reasons,
        failures: this.judgement.failures.length, freeRunFailures: (this.judgement.free_run?.failures ?? []).length,
        residualsClean: residualsClean(this.judgement) } : null,
      choice: [...this.choice],
      seq: this.seq,
      drawn: this.drawn ?? null,
      fit: this.sim?.fit_percent ?? null,
      baselineFit: this.sim?.baseline_fit_percent ?? null,
      ladder: this.result ? this.rungs() : [],
      simMs: this.simMs,
      ghost: this.ghost ?? null,
      cursor: this.link?.cursor ?? null,
      zoom: this.link?.zoom ?? null,
      playback: this.playback ? { t: this.playback.t, paused: this.playback.paused } : null,
    };
  }

  destroyBody() {
    this.curves?.destroy();
    this.residuals?.destroy();
    this.freeRun?.destroy();
    this.view3d?.destroy();
    this.playback?.destroy();
    this.guided?.destroy();
    this.modeshapes?.destroy();
    this.ladder?.destroy();
    this.found?.destroy();
    this.userEffect?.destroy();
    this.body.replaceChildren();
  }

  destroy() {
    this.closed = true;
    this.abort?.abort();
    this.timers.forEach(clearTimeout);
    clearTimeout(this._ghostTimer);
    this.destroyBody();
  }
}

function capital(s) { return s ? s[0].toUpperCase() + s.slice(1) : s; }
