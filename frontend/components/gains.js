// The gains panel: K, L (or the controller's own gains) and the weights Q, R as tables;
// apply new gains or design from weights; a refused set shows the server's reason.

import { h, showError, clearError } from './feedback.js';
import { CHANNELS } from './physics.js';

const GAIN_KEYS = ['K', 'L', 'kp', 'kd', 'ki'];
const WEIGHT_KEYS = ['Q', 'R', 'bandwidth', 'damping', 'integral_ratio', 'Qo', 'Ro', 'QN', 'RN', 'S', 'horizon', 'torque_noise'];
const LQG = new Set(['lqr', 'lqr-kalman', 'lqr-finite']);
/** State names as symbols, from the one label table (physics.js). */
const PRETTY = new Proxy({}, { get: (_, k) => (typeof k === 'string' && CHANNELS[k] ? CHANNELS[k].symbol : undefined) });

export class GainsPanel {
  /** @param {HTMLElement} parent @param {import('../app.js').AppContext} ctx */
  constructor(parent, ctx) {
    this.ctx = ctx;
    this.exp = null;
    this.gains = null;
    this.summary = h('p', { class: 'muted' }, 'Start an experiment to see its gains.');
    this.tables = h('div', { class: 'gain-tables' });
    this.mode = h('select', { id: 'gains-mode', name: 'mode', 'data-operator': true },
      h('option', { value: 'gains' }, 'gains (set directly)'),
      h('option', { value: 'weights' }, 'weights (design)'));
    this.text = h('textarea', { id: 'gains-json', name: 'gains', rows: 5, spellcheck: 'false', 'data-operator': true,
      'aria-describedby': 'gains-help gains-error' });
    this.force = h('input', { id: 'gains-force', type: 'checkbox', name: 'force', 'data-operator': true });
    this.apply = h('button', { type: 'submit', id: 'gains-apply', 'data-operator': true }, 'Apply');
    this.err = h('p', { id: 'gains-error', class: 'error-text', role: 'alert' });
    this.form = h('form', { class: 'gains-form', novalidate: true },
      h('div', { class: 'row' }, h('label', { for: 'gains-mode' }, 'Edit'), this.mode),
      h('label', { for: 'gains-json' }, 'JSON'),
      this.text,
      h('p', { id: 'gains-help', class: 'help' },
        'Matrices as nested lists, rows and columns in the order of the tables; a square weight may be given as its diagonal. ' +
        'A set that makes the closed loop unstable is refused with the largest eigenvalue magnitude.'),
      h('div', { class: 'check' }, this.force, h('label', { for: 'gains-force' }, 'force (accept a set the controller warns about)')),
      h('div', { class: 'row' }, this.apply),
      this.err);
    this.el = h('section', { class: 'panel gains', 'aria-labelledby': 'gains-h' },
      h('h2', { id: 'gains-h' }, 'Gains'), this.summary,
      h('div', { class: 'gains-body' }, this.tables, this.form));
    parent.append(this.el);
    this.mode.addEventListener('change', () => this.prefill());
    this.form.addEventListener('submit', (e) => { e.preventDefault(); this.submit(); });
    this.setEnabled(false);
  }

  setEnabled(on) {
    for (const el of [this.mode, this.text, this.force, this.apply]) el.disabled = !on;
  }

  /** @param {any|null} exp the experiment (summary), null for none */
  async load(exp) {
    this.exp = exp;
    clearError(this.err, this.form);
    if (!exp) { this.render(null); this.setEnabled(false); return; }
    try {
      const r = await this.ctx.api.get(`/api/experiments/${exp.id}/gains`);
      this.render(r.gains);
      this.prefill();
      this.setEnabled(exp.state === 'running');
    } catch (e) { showError(this.err, e); }
  }

  render(g) {
    this.gains = g;
    this.tables.replaceChildren();
    if (!g) { this.summary.textContent = 'Start an experiment to see its gains.'; return; }
    const lam = g.max_eigenvalue_magnitude;
    this.summary.textContent = `${g.controller}${g.preset ? ` (${g.preset})` : ''} · largest closed-loop |λ| ` +
      `${lam != null ? lam.toFixed(5) : '?'}${g.forced ? ' · FORCED' : ''}`;
    const state = (g.state || g.joints || []).map((s) => PRETTY[s] ?? s);
    const meas = (g.measurement || []).map((s) => PRETTY[s] ?? s);
    for (const k of GAIN_KEYS) if (g[k] != null) this.tables.append(matrixTable(k, g[k], k === 'L' ? state : null, k === 'L' ? meas : state));
    const w = g.weights || {};
    for (const k of WEIGHT_KEYS.slice(0, 5)) if (w[k] != null) this.tables.append(matrixTable(k, w[k], k === 'Q' ? state : null, k === 'Q' ? state : (k === 'R' ? ['τ'] : state)));
  }

  prefill() {
    const g = this.gains;
    if (!g) { this.text.value = ''; return; }
    let obj;
    if (this.mode.value === 'gains') {
      obj = LQG.has(g.controller) ? (g.controller === 'lqr-finite' ? { L: g.L } : { K: g.K[0] })
        : Object.fromEntries(['kp', 'kd', 'ki'].filter((k) => g[k] != null).map((k) => [k, g[k]]));
    } else {
      const w = g.weights || {};
      obj = LQG.has(g.controller) ? { Q: diagIfDiagonal(w.Q), R: w.R?.[0]?.[0] ?? w.R }
        : Object.fromEntries(Object.entries(w));
    }
    this.text.value = compactJson(obj);
  }

  async submit() {
    clearError(this.err, this.form);
    if (!this.exp) return;
    let value;
    try {
      value = JSON.parse(this.text.value);
    } catch (e) {
      showError(this.err, new Error(`not valid JSON: ${e.message}`));
      this.text.setAttribute('aria-invalid', 'true');
      return;
    }
    const body = { [this.mode.value]: value, force: this.force.checked };
    this.apply.disabled = true;
    try {
      const r = await this.ctx.api.put(`/api/experiments/${this.exp.id}/gains`, body);
      this.render(r.gains);
      this.ctx.toast(`new ${this.mode.value === 'gains' ? 'gains' : 'design'} in force: largest |λ| ${r.gains.max_eigenvalue_magnitude.toFixed(5)}`);
    } catch (e) {
      showError(this.err, e, this.form);
      this.text.setAttribute('aria-invalid', 'true');
    } finally {
      this.apply.disabled = false;
    }
  }
}

/** A square weight as its diagonal when it is exactly diagonal (the server takes either). */
export function diagIfDiagonal(M) {
  if (!Array.isArray(M) || !Array.isArray(M[0])) return M;
  const off = M.some((row, i) => row.some((v, j) => i !== j && v !== 0));
  return off ? M : M.map((row, i) => row[i]);
}

/**
 * JSON on few lines, numbers at full precision: JSON.stringify writes the shortest decimal that
 * reads back as the same double, so the form's pre-filled weights are the server's exactly (rounded
 * to 6 digits, a positive semidefinite Q with a small eigenvalue is no longer semidefinite).
 */
export function compactJson(obj) {
  return JSON.stringify(obj, null, 1)
    .replace(/\[\s+([^[\]]*?)\s+\]/g, (m, inner) => `[${inner.replace(/\s+/g, ' ')}]`);
}

function matrixTable(name, value, rowLabels, colLabels) {
  const rows = Array.isArray(value) ? (Array.isArray(value[0]) ? value : [value]) : [[value]];
  const fmt = (v) => (typeof v !== 'number' ? String(v) : Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(3) : v.toPrecision(5));
  const cols = rows[0].length;
  const head = h('tr', {}, h('td', {}),
    ...Array.from({ length: cols }, (_, j) => h('th', { scope: 'col' }, colLabels?.[j] ?? String(j + 1))));
  const body = rows.map((r, i) => h('tr', {}, h('th', { scope: 'row' }, rowLabels?.[i] ?? (rows.length > 1 ? String(i + 1) : '')),
    ...r.map((v) => h('td', {}, fmt(v)))));
  return h('table', { class: 'matrix', 'data-name': name },
    h('caption', {}, name), h('thead', {}, head), h('tbody', {}, ...body));
}
