// The thesis's measured mode shapes (seed 001 appendix B: 25 trials at three points, normalised
// to point 3) against its theory and this rig's model at the same ξ = x/L:
// GET /api/identify/thesis-shapes?rig=… (docs/identify.md, "Mode shapes").

import { h } from './feedback.js';
import { XYPlot } from './xyplot.js';
import { fmt } from './spectrum.js';

const ARM = { thick: 'thick arm', thin: 'thin arm', double_thin: 'double thin arm' };

export class ThesisShapes {
  /** @param {HTMLElement} parent @param {any[]} tables the route's answer */
  constructor(parent, tables) {
    this.tables = tables;
    this.select = h('select', { id: 'thesis-table', name: 'table' }, ...tables.map((t, i) => h('option', { value: String(i) },
      `${t.table}: ${ARM[t.arm] ?? t.arm}, ${t.tip_mass ? 'with' : 'no'} tip mass, mode ${t.mode}`)));
    this.plotBox = h('div', { class: 'thesis-plot' });
    this.tableBox = h('div', { class: 'thesis-table' });
    this.el = h('div', { class: 'thesis' },
      h('div', { class: 'row' }, h('label', { for: 'thesis-table' }, 'Table'), this.select),
      h('div', { class: 'two' }, this.plotBox, this.tableBox));
    parent.append(this.el);
    this.plot = null;
    this.select.addEventListener('change', () => this.show(Number(this.select.value)));
    this.show(0);
  }

  show(i) {
    const t = this.tables[i];
    this.plot?.destroy();
    const c = t.curve || {};
    const rigModel = t.model?.['clamped-free'] ? 'clamped-free' : Object.keys(t.model || {})[0];
    this.plot = new XYPlot(this.plotBox, {
      title: `${t.table} deflection shape, mode ${t.mode}`, xLabel: 'ξ = x/L (1)', yLabel: `deflection / point 3's (1)`,
      height: 260,
      series: [{ label: 'thesis theory', color: '#7b2cbf', dash: [6, 4] },
        { label: `model of ${t.model_rig ?? 'the rig'}`, color: '#5c6b7a' },
        { label: `measured mean ± sd (${t.n_trials} trials)`, color: '#d9480f', kind: 'points', size: 7 }],
    });
    this.plot.setData([
      c.xi ? { x: c.xi, y: c.theory } : null,
      c.xi && c.model ? { x: c.xi, y: c.model } : null,
      { x: t.xi, y: t.measured_mean, err: t.measured_std },
    ], { caption: `normalised at ξ = ${fmt(c.xi_ref ?? t.xi[t.xi.length - 1], 4)}` });
    const models = Object.keys(t.model || {});
    this.tableBox.replaceChildren(h('table', { class: 'metrics', id: 'thesis-points' },
      h('caption', { class: 'muted' }, `${t.table}: per measuring point, mean and spread over ${t.n_trials} trials`),
      h('thead', {}, h('tr', {}, ...['point', 'ξ', 'mean', 'sd', 'theory', 'theory error',
        ...models.map((b) => `model (${b})`)].map((s) => h('th', { scope: 'col' }, s)))),
      h('tbody', {}, ...t.xi.map((xi, k) => h('tr', {},
        h('th', { scope: 'row' }, String(k + 1)), h('td', {}, fmt(xi, 4)),
        h('td', {}, fmt(t.measured_mean[k], 4)), h('td', {}, fmt(t.measured_std[k], 2)),
        h('td', {}, fmt(t.theory[k], 4)),
        h('td', {}, t.theory_error_percent?.[k] != null ? `${fmt(t.theory_error_percent[k], 2)} %` : '–'),
        ...models.map((b) => h('td', { class: b === rigModel ? 'strong' : '' }, fmt(t.model[b].shape[k], 4))))))));
  }

  destroy() {
    this.plot?.destroy();
    this.el.remove();
  }
}
