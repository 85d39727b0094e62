// One verdict on the analysis page (issue 16): every panel takes its message from the server's
// judgement (analysis/verdict.py), none recomputes a rule of its own. A judgement here is the
// server's object, whole: {explained, reasons, startup, prediction, free_run, failures, residuals}
// (the simulate route sends it so; `fromResult` assembles it from an analysis JSON). The model
// the analysis found is judged once, by the analysis: while the switches show that model, the
// page reads the analysis's judgement; any other model, the server's judgement of that choice.
// This module also draws the free run: the model run open loop from the judged start, its
// initial state and fitted parameters re-estimated, with the windows where it leaves the noise.

import { h } from './feedback.js';
import { Plot } from './plot.js';
import { addHooks, COLORS, shadeHooks } from './curves.js';
import { channel, effectName } from './physics.js';

/** What each reason of `judgement.reasons` means, in the page's words. */
export const REASONS = {
  prediction: 'its prediction error is larger than the noise explains',
  failure_windows: 'its prediction leaves the noise band in places (shaded red on the curves)',
  free_run: 'its free run parts from the record (shaded red on the free-run curves)',
  residual_pattern: 'what is left has a pattern in time',
  residual_input: 'what is left follows the input',
  terms: 'a term of clear form is left',
};

/**
 * The whole judgement of the analysis's own model, from an analysis JSON (older stored results
 * without `judgement`: what they have, judged by the same fields).
 * @param {any} r the analysis result
 */
export function fromResult(r) {
  const j = r.judgement ?? {};
  return {
    explained: j.explained ?? r.explained,
    reasons: j.reasons ?? r.unexplained?.reasons ?? [],
    startup: j.startup ?? null,
    prediction: j.prediction ?? null,
    free_run: j.free_run ?? { failures: r.failures?.free_run ?? [], within_noise: !(r.failures?.free_run ?? []).length },
    failures: r.failures?.final ?? [],
    residuals: r.residuals ?? {},
  };
}

function close(a, b) {
  if (Array.isArray(a) || Array.isArray(b)) {
    return Array.isArray(a) && Array.isArray(b) && a.length === b.length && a.every((x, i) => close(x, b[i]));
  }
  return typeof a === 'number' && typeof b === 'number' && Math.abs(a - b) <= 1e-12 * Math.max(1, Math.abs(a), Math.abs(b));
}

/**
 * Is this choice of effects the analysis's own model (its effects at the joint fit's values)?
 * @param {{effect: string, params: Record<string, any>}[]} chosen @param {{effect: string, params: Record<string, any>}[]} found
 */
export function sameModel(chosen, found) {
  if (chosen.length !== found.length) return false;
  const byId = new Map(found.map((e) => [e.effect, e.params]));
  return chosen.every((e) => {
    const p = byId.get(e.effect);
    if (!p) return false;
    const keys = Object.keys(p);
    return keys.length === Object.keys(e.params).length && keys.every((k) => close(e.params[k], p[k]));
  });
}

/** True when every channel's residual is white and independent of the input (the judgement's own flags). */
export function residualsClean(j) {
  return Object.values(j.residuals ?? {}).every((s) => s.white && s.independent_of_input);
}

/** One sentence on a judgement: explained, or which parts failed. @param {string} who e.g. "Your model" */
export function verdictSentence(j, who) {
  if (j.explained) return `${who} explains the record within its noise: its prediction, its free run and its residuals all pass.`;
  const why = (j.reasons ?? []).map((k) => REASONS[k] ?? k);
  return `${who} does not explain the record: ${why.join('; ')}.`;
}

/** The judged span, in words (what the start-up leaves out and why). */
export function startupSentence(j) {
  const s = j.startup;
  return s ? `Judged from ${s.to_s.toFixed(2)} s: ${s.reason}.` : '';
}

/** The free run in words, from `judgement.free_run`. */
export function freeRunSentence(fr, explainedModel) {
  if (!fr || !fr.channels) return '';
  const worst = Object.entries(fr.channels).sort((a, b) => b[1] - a[1])[0];
  const ws = fr.failures ?? [];
  const shifts = Object.keys(fr.parameters ?? {});
  const corr = `initial state${shifts.length ? ` and ${shifts.map(effectName).join(', ')}` : ''} re-estimated on it`;
  if (!ws.length) {
    return `The free run (${corr}) stays within the noise band everywhere`
      + (worst ? ` (its RMS error at most ${worst[1].toFixed(1)}× the noise, in ${channel(worst[0]).symbol}).` : '.');
  }
  const w = ws[0];
  let text = `The free run (${corr}) leaves the noise band in ${ws.length} window${ws.length > 1 ? 's' : ''}`
    + ` (worst ${w.t0.toFixed(2)}–${w.t1.toFixed(2)} s, ${Math.round(w.peak_ratio)}× the noise in ${w.channels.map((c) => channel(c).symbol).join(', ')})`
    + (explainedModel ? '.' : ': a slow effect the short prediction hides.');
  const sp = fr.suspects?.[0];
  if (sp) text += ` It points to ${effectName(sp.effect)} (with it the free run stays within ${sp.free_run_ratio.toFixed(1)}× the noise).`;
  return text;
}

export class FreeRunPanel {
  /**
   * The free run of the model shown, one plot per channel, its failure windows shaded.
   * @param {HTMLElement} parent @param {string[]} channels @param {import('./plot.js').TimeLink} link
   */
  constructor(parent, channels, link) {
    this.channels = channels;
    this.failures = [];
    this.text = h('p', { id: 'free-run', class: 'failures', 'aria-live': 'polite' });
    this.grid = h('div', { class: 'charts free-run-curves' });
    this.el = h('div', { class: 'free-run' }, this.text, this.grid);
    parent.append(this.el);
    this.plots = channels.map((c) => {
      const info = channel(c);
      const p = new Plot(this.grid, {
        title: `${info.symbol}: free run`, yLabel: `${info.symbol} (${info.unit})`, height: 150, link,
        series: [
          { key: 'measured', label: 'measured', color: COLORS.meas, scale: info.scale },
          { key: 'free', label: 'free run', color: COLORS.model, scale: info.scale },   // on top: it follows the record closely
        ],
      });
      p.el.dataset.channel = c;
      p.el.dataset.plot = 'free-run';
      addHooks(p, shadeHooks(() => this.windowsFor(c), () => null));
      return p;
    });
  }

  windowsFor(c) {
    return this.failures.filter((w) => !w.channels || w.channels.includes(c))
      .map((w) => ({ t0: w.t0, t1: w.t1, label: `${Math.round(w.peak_ratio)}× noise` }));
  }

  /** @param {any} series the simulate route's series (`free_run`, null before the judged start) @param {any} j the judgement shown */
  update(series, j) {
    const fr = j.free_run ?? {};
    this.failures = fr.failures ?? [];
    this.text.textContent = freeRunSentence(fr, j.explained);
    this.text.dataset.count = String(this.failures.length);
    this.text.dataset.withinNoise = String(!this.failures.length);
    this.plots.forEach((p, k) => {
      const c = this.channels[k];
      const n = this.windowsFor(c).length;
      p.el.dataset.failures = String(n);
      p.setData(series.t, [series.measured[c], series.free_run?.[c] ?? series.t.map(() => null)]);
      p.readout.textContent = n ? `${n} failure window${n > 1 ? 's' : ''}` : 'within the noise';
    });
  }

  destroy() { for (const p of this.plots) p.destroy(); this.el.remove(); }
}
