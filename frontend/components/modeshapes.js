// The mode-shape check: the thesis's measured mode shapes (appendix B of seed 001: each
// mode's deflection at three points along the beam, 25 trials, normalised to point 3)
// against the thesis's theory and this rig's model, as φ(ξ) over ξ = x/L.

import { h, showError, clearError } from './feedback.js';
import { Plot } from './plot.js';
import { addHooks } from './curves.js';
import { modeShapes } from '../api.js';
import { num } from './physics.js';

const C = { theory: '#1a7a34', model: '#d9480f', meas: '#1f5fbf', trial: 'rgba(31, 95, 191, 0.35)' };

export class ModeShapePanel {
  /** @param {HTMLElement} parent @param {import('../app.js').AppContext} ctx @param {string} rig */
  constructor(parent, ctx, rig) {
    this.ctx = ctx;
    this.rig = rig;
    this.tables = [];
    this.current = null;
    this.select = h('select', { id: 'modeshape-table', name: 'table' });
    this.trials = h('input', { id: 'modeshape-trials', type: 'checkbox' });
    this.err = h('p', { id: 'modeshape-error', class: 'error-text', role: 'alert' });
    this.table = h('div', { class: 'modeshape-table' });
    this.plotBox = h('div', { class: 'modeshape-plot' });
    this.el = h('section', { class: 'panel modeshapes', 'aria-labelledby': 'ms-h' },
      h('h2', { id: 'ms-h' }, 'Mode-shape check: model against the thesis\'s measurements'),
      h('p', { class: 'help' }, 'Each bending mode\'s deflection measured at three points of the beam over 25 trials, normalised to the third point. '
        + 'Where the model\'s curve misses the points, its mode shapes (and so what it reads from the strain gauges) are off.'),
      h('div', { class: 'row' }, h('label', { for: 'modeshape-table' }, 'Table'), this.select,
        this.trials, h('label', { for: 'modeshape-trials' }, 'show all 25 trials')),
      this.err,
      h('div', { class: 'modeshape-body' }, this.plotBox, this.table));
    parent.append(this.el);
    this.plot = new Plot(this.plotBox, { title: 'Mode shape φ(ξ)', xLabel: 'ξ = x/L (–)', yLabel: 'φ / φ(ξ₃) (–)', height: 240,
      series: [{ label: 'thesis theory', color: C.theory, dash: [5, 4] }, { label: `model (${rig})`, color: C.model }] });
    addHooks(this.plot, { draw: [(u) => this.drawPoints(u)] });
    this.plot.readout.textContent = 'blue: measured mean ± sd';
    this.select.addEventListener('change', () => this.show(this.select.value));
    this.trials.addEventListener('change', () => this.plot.u.redraw(false, false));
  }

  async init() {
    clearError(this.err);
    try {
      this.tables = await modeShapes(this.ctx.api, undefined, this.rig);
    } catch (e) { showError(this.err, e); return; }
    this.select.replaceChildren(...this.tables.map((t) => h('option', { value: t.table },
      `${t.table}: mode ${t.mode}, ${t.arm} arm${t.tip_mass ? ', tip mass' : ''}`)));
    if (this.tables.length) this.show(this.tables[0].table);
  }

  show(name) {
    const t = this.tables.find((x) => x.table === name);
    if (!t) return;
    this.current = t;
    this.plot.setData(t.curve.xi, [t.curve.theory, t.curve.model ?? t.curve.xi.map(() => null)]);
    const model = t.model ? Object.entries(t.model) : [];
    const own = t.own_arm;
    const head = ['ξ', 'measured (mean ± sd)', 'theory', 'theory error', ...(own ? ['its own arm'] : []),
      ...model.map(([b]) => `this rig, ${b}`)];
    this.table.replaceChildren(h('table', { class: 'metrics', id: 'modeshape-values' },
      h('caption', { class: 'muted' }, `${t.table}: mode ${t.mode} of the ${t.arm} arm${t.tip_mass ? ' with the tip mass' : ''}`),
      h('thead', {}, h('tr', {}, ...head.map((x) => h('th', { scope: 'col' }, x)))),
      h('tbody', {}, ...t.xi.map((xi, i) => h('tr', {},
        h('th', { scope: 'row' }, num(xi, 3)),
        h('td', {}, `${num(t.measured_mean[i], 4)} ± ${sd(t.measured_std[i], t.measured_mean[i])}`),
        h('td', {}, num(t.theory[i], 4)),
        h('td', {}, t.theory_error_percent[i] == null ? '–' : `${t.theory_error_percent[i].toFixed(1)} %`),
        ...(own ? [h('td', {}, `${num(own.shape[i], 4)} (${errPct(t.measured_mean[i], own.shape[i])})`)] : []),
        ...model.map(([, m]) => h('td', {}, `${num(m.shape[i], 4)} (${errPct(t.measured_mean[i], m.shape[i])})`))))),
      own ? h('p', { class: own.flagged ? 'help ownarm flagged' : 'help ownarm' },
        `Its own arm: the ${t.arm} arm's hub ratio η = I_h/(ρAL³) = ${num(own.eta, 3)} ± ${num(own.eta_sd, 2)}`
        + (t.tip_mass ? `, tip ratio μ = M/(ρAL) = ${num(own.mu, 3)} ± ${num(own.mu_sd, 2)}` : '')
        + ` (fitted to its tables; ${own.hub}). Point 2 is ${Math.abs(own.z_point2).toFixed(1)} standard errors from it`
        + (own.flagged ? ': more than 3, the model misses this table. ' : '. ')
        + 'This rig is another arm (its own hub and tip), so its columns compare different beams. ' + own.note) : ''));
  }

  /** The measured points: mean ± sd as error bars, or every trial. */
  drawPoints(u) {
    const t = this.current;
    if (!t) return;
    const { ctx } = u;
    const d = devicePixelRatio;
    ctx.save();
    if (this.trials.checked) {
      ctx.fillStyle = C.trial;
      for (const trial of t.trials) {
        trial.forEach((v, i) => {
          ctx.beginPath();
          ctx.arc(u.valToPos(t.xi[i], 'x', true), u.valToPos(v, 'y', true), 2 * d, 0, 2 * Math.PI);
          ctx.fill();
        });
      }
    }
    ctx.strokeStyle = C.meas;
    ctx.fillStyle = C.meas;
    ctx.lineWidth = 1.5 * d;
    t.xi.forEach((xi, i) => {
      const x = u.valToPos(xi, 'x', true);
      const m = t.measured_mean[i];
      const s = t.measured_std[i];
      const y0 = u.valToPos(m - s, 'y', true);
      const y1 = u.valToPos(m + s, 'y', true);
      ctx.beginPath();
      ctx.moveTo(x, y0); ctx.lineTo(x, y1);
      ctx.moveTo(x - 4 * d, y0); ctx.lineTo(x + 4 * d, y0);
      ctx.moveTo(x - 4 * d, y1); ctx.lineTo(x + 4 * d, y1);
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(x, u.valToPos(m, 'y', true), 4 * d, 0, 2 * Math.PI);
      ctx.fill();
    });
    ctx.restore();
  }

  destroy() { this.plot.destroy(); this.el.remove(); }
}

/** A standard deviation; rounding noise of identical trials is 0. */
function sd(s, mean) { return s <= 1e-9 * Math.max(1e-12, Math.abs(mean)) ? '0' : num(s, 2); }

function errPct(meas, model) {
  if (!(Math.abs(model) > 0)) return '–';
  return `${(100 * (meas - model) / model).toFixed(1)} %`;
}
