// Compare two sessions: overlay them aligned on their first setpoint step (τ = t − t_step),
// the difference traces, and a table of rise time, overshoot, settling time and residual
// vibration for each (lib/stepmetrics.js).

import { h, showError } from '../components/feedback.js';
import { Plot } from '../components/plot.js';
import { firstStep, stepMetrics, resample } from '../lib/stepmetrics.js';

export const title = 'Compare';

const PRE_S = 0.5;          // shown before the step
const MAX_POST_S = 10;      // shown after it, at most
const COLORS = { a: '#1f5fbf', b: '#d9480f', sp: '#1a8a3a', d: '#5c2d91' };
const KIND = {
  flexible_arm: { keys: ['theta'], sp: { theta: 'setpoint' }, y: { theta: 'theta' }, units: { theta: 'rad' },
    sym: { theta: 'θ' }, effort: 'torque', effortLabel: 'τ (N m)' },
  scara: { keys: ['theta1', 'theta2', 'd3'], sp: { theta1: 'sp_theta1', theta2: 'sp_theta2', d3: 'sp_d3' },
    y: { theta1: 'theta1', theta2: 'theta2', d3: 'd3' }, units: { theta1: 'rad', theta2: 'rad', d3: 'm' },
    sym: { theta1: 'θ₁', theta2: 'θ₂', d3: 'd₃' }, effort: { theta1: 'tau1', theta2: 'tau2', d3: 'f3' },
    effortLabel: { theta1: 'τ₁ (N m)', theta2: 'τ₂ (N m)', d3: 'f₃ (N)' } },
};

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx @param {string[]} params */
export function mount(root, ctx, params) {
  const page = new ComparePage(root, ctx, params[0], params[1]);
  page.init();
  window.armlab.compare = page;
  return { unmount: () => { page.destroy(); if (window.armlab.compare === page) delete window.armlab.compare; } };
}

class ComparePage {
  constructor(root, ctx, a, b) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.ids = { a, b };
    this.plots = [];
    this.err = h('p', { id: 'compare-error', class: 'error-text', role: 'alert' });
    this.status = h('p', { class: 'muted', role: 'status', 'aria-live': 'polite' }, 'loading both sessions …');
    this.legend = h('div', { class: 'row' });
    this.table = h('div', { id: 'metrics' });
    this.plotBox = h('div', { class: 'charts' });
    root.append(h('section', { class: 'panel', 'aria-labelledby': 'cmp-h' },
      h('h2', { id: 'cmp-h' }, `Compare ${a.slice(0, 8)} and ${b.slice(0, 8)}`),
      h('p', { class: 'help' }, 'Both runs are aligned on their first setpoint step: τ = 0 is the moment each step started.'),
      this.legend, this.status, this.err, this.table),
    h('section', { class: 'panel', 'aria-label': 'overlay plots' }, this.plotBox));
  }

  async init() {
    try {
      const [A, B] = await Promise.all([this.load(this.ids.a), this.load(this.ids.b)]);
      if (A.info.rig_kind !== B.info.rig_kind) throw new Error(`cannot compare a ${A.info.rig_kind} session with a ${B.info.rig_kind} one`);
      const post = Math.min(MAX_POST_S, A.info.t_last - A.step.t0, B.info.t_last - B.step.t0);
      if (!(post > 0.2)) throw new Error('one of the sessions ends within 0.2 s of its step: nothing to compare');
      await Promise.all([this.window(A, post), this.window(B, post)]);
      this.result = { A, B, post };
      this.render(A, B);
    } catch (e) {
      showError(this.err, e);
      this.status.textContent = '';
    }
  }

  /** Session metadata, its first step, and (arm) the tip-deflection gain from its rig file. */
  async load(id) {
    const info = await this.api.get(`/api/sessions/${id}`);
    const k = KIND[info.rig_kind];
    if (!k) throw new Error(`session ${id.slice(0, 8)}: a ${info.rig_kind} session cannot be compared`);
    const have = new Set(info.channels || []);
    const spCh = k.keys.map((key) => k.sp[key]).filter((c) => have.has(c));
    let overview = null;
    if (spCh.length) {
      const r = await this.api.get(`/api/sessions/${id}/samples`, { channels: ['t', ...spCh].join(','), max_points: 20000 });
      overview = { t: r.columns.t, sp: Object.fromEntries(k.keys.filter((key) => have.has(k.sp[key])).map((key) => [key, r.columns[k.sp[key]]])) };
    }
    const step = firstStep(info.events, k.keys, overview);
    if (!step) throw new Error(`session ${id.slice(0, 8)} has no setpoint step to align on (no setpoint event or channel change)`);
    let gain = null;
    if (info.rig_kind === 'flexible_arm' && ['eps1', 'eps2', 'eps3'].every((c) => have.has(c))) {
      gain = (await this.api.get('/api/view3d/geometry', { session: id })).tip_strain_gain;
    }
    return { id, info, step, gain, have };
  }

  /** Full-rate samples around the step; τ, the response, its setpoint, effort and vibration. */
  async window(S, post) {
    const k = KIND[S.info.rig_kind];
    const key = S.step.key;
    const effort = typeof k.effort === 'string' ? k.effort : k.effort[key];
    const want = ['t', k.y[key], k.sp[key], effort, ...(S.gain ? ['eps1', 'eps2', 'eps3'] : [])].filter((c) => S.have.has(c));
    const r = await this.api.get(`/api/sessions/${S.id}/samples`, {
      channels: [...new Set(want)].join(','), t0: S.step.t0 - PRE_S, t1: S.step.t0 + post, max_points: 20000 });
    const c = r.columns;
    const n = c.t.length;
    S.tau = Float64Array.from(c.t, (t) => t - S.step.t0);
    S.y = Float64Array.from(c[k.y[key]], nan);
    S.sp = c[k.sp[key]] ? Float64Array.from(c[k.sp[key]], nan) : null;
    S.effort = c[effort] ? Float64Array.from(c[effort], nan) : null;
    if (S.gain) {
      S.tip = new Float64Array(n);
      for (let i = 0; i < n; i++) S.tip[i] = S.gain[0] * c.eps1[i] + S.gain[1] * c.eps2[i] + S.gain[2] * c.eps3[i];
    } else {
      S.tip = null;
    }
    const vibration = S.tip ?? S.y.map((v) => v - S.step.to);
    S.metrics = stepMetrics(S.tau, S.y, { t0: 0, from: S.step.from, to: S.step.to }, { vibration });
    S.decimation = r.step;
  }

  render(A, B) {
    const k = KIND[A.info.rig_kind];
    const key = A.step.key;
    const unit = k.units[key];
    const sym = k.sym[key];
    const label = (S, tag) => `${tag}: ${S.id.slice(0, 8)} (${S.info.controller ?? S.info.kind})`;
    this.legend.replaceChildren(
      h('span', {}, h('span', { class: 'swatch', style: `background:${COLORS.a}` }), label(A, 'A')),
      h('span', {}, h('span', { class: 'swatch', style: `background:${COLORS.b}` }), label(B, 'B')));
    this.status.textContent = `A steps ${sym} ${fmt(A.step.from)} → ${fmt(A.step.to)} ${unit} at t = ${A.step.t0.toFixed(3)} s; ` +
      `B ${fmt(B.step.from)} → ${fmt(B.step.to)} ${unit} at t = ${B.step.t0.toFixed(3)} s (from their ${A.step.source === 'event' ? 'setpoint events' : 'setpoint channels'}).`;

    const x = A.tau;
    const bOnA = (arr) => resample(B.tau, arr, x);
    const diff = (a, b) => Float64Array.from(a, (v, i) => b[i] - v);
    const add = (spec, ys) => { const p = new Plot(this.plotBox, { xLabel: 'τ = t − t_step (s)', height: 220, ...spec }); p.setData(x, ys); this.plots.push(p); };
    add({ title: `${sym}, aligned on the step`, yLabel: `${sym} (${unit})`, series: [
      { key: 'a', label: `${sym} A`, color: COLORS.a, width: 1.8 }, { key: 'b', label: `${sym} B`, color: COLORS.b, width: 1.8 },
      { key: 'sp', label: 'setpoint A', color: COLORS.sp, dash: [6, 4] }] },
    [A.y, bOnA(B.y), A.sp ?? new Float64Array(x.length).fill(NaN)]);
    add({ title: `Difference ${sym} B − A`, yLabel: `Δ${sym} (${unit})`, series: [{ key: 'd', label: `${sym} B − A`, color: COLORS.d }] },
      [diff(A.y, bOnA(B.y))]);
    if (A.tip && B.tip) {
      add({ title: 'Tip deflection (from the strain gauges)', yLabel: 'u(L) (mm)', series: [
        { key: 'a', label: 'A', color: COLORS.a, scale: 1000 }, { key: 'b', label: 'B', color: COLORS.b, scale: 1000 }] },
      [A.tip, bOnA(B.tip)]);
      add({ title: 'Difference tip deflection B − A', yLabel: 'Δu(L) (mm)', series: [{ key: 'd', label: 'B − A', color: COLORS.d, scale: 1000 }] },
        [diff(A.tip, bOnA(B.tip))]);
    } else if (A.effort && B.effort) {
      const el = typeof k.effortLabel === 'string' ? k.effortLabel : k.effortLabel[key];
      add({ title: 'Effort', yLabel: el, series: [{ key: 'a', label: 'A', color: COLORS.a }, { key: 'b', label: 'B', color: COLORS.b }] },
        [A.effort, bOnA(B.effort)]);
    }
    this.renderTable(A, B, sym, unit);
  }

  renderTable(A, B, sym, unit) {
    const vibUnit = A.tip ? 'mm' : unit;
    const vibScale = A.tip ? 1000 : 1;
    const rows = [
      ['step', (S) => `${fmt(S.step.from)} → ${fmt(S.step.to)}`, unit, null],
      ['rise time (10–90 %)', (S) => S.metrics.rise_time, 's', 1],
      ['overshoot', (S) => S.metrics.overshoot_pct, '%', 1],
      ['settling time (±2 %)', (S) => S.metrics.settling_time, 's', 1],
      [A.tip ? 'residual vibration (tip, RMS after settling)' : `residual vibration (${sym} RMS after settling)`,
        (S) => (S.metrics.residual_vibration == null ? null : S.metrics.residual_vibration * vibScale), vibUnit, 1],
      ['final error', (S) => S.metrics.final_error, unit, 1],
    ];
    const cell = (v) => (v == null ? '–' : typeof v === 'string' ? v : fmt(v));
    const body = rows.map(([name, get, u, numeric]) => {
      const a = get(A);
      const b = get(B);
      const d = numeric && a != null && b != null ? b - a : null;
      return h('tr', { 'data-metric': name.split(' ')[0] },
        h('th', { scope: 'row' }, name), h('td', { class: 'unit' }, u),
        h('td', { 'data-session': 'a' }, cell(a)), h('td', { 'data-session': 'b' }, cell(b)), h('td', {}, cell(d)));
    });
    const notSettled = [A, B].filter((S) => S.metrics.settling_time == null).map((S) => S.id.slice(0, 8));
    this.table.replaceChildren(h('table', { class: 'metrics', id: 'metrics-table' },
      h('caption', {}, `Step response of ${sym} (window ${PRE_S} s before to ${this.result.post.toFixed(1)} s after the step)`),
      h('thead', {}, h('tr', {}, ...['metric', 'unit', `A ${A.id.slice(0, 8)}`, `B ${B.id.slice(0, 8)}`, 'B − A'].map((t) => h('th', { scope: 'col' }, t)))),
      h('tbody', {}, ...body)),
    notSettled.length ? h('p', { class: 'help' }, `– : ${notSettled.join(', ')} did not settle within ±2 % inside the window.`) : '');
  }

  destroy() { for (const p of this.plots) p.destroy(); }
}

function nan(v) { return v == null ? NaN : v; }

function fmt(v) {
  if (v == null || !Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(3) : v.toFixed(a < 1 ? 4 : 3);
}
