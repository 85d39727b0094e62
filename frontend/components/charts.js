// The four telemetry plots of a rig kind (live page and replay): which channels, in
// which units, with setpoint and estimates beside the measurement.

import { StripChart, TimeLink } from './plot.js';

const C = { meas: '#1f5fbf', sp: '#1a8a3a', est: '#d9480f', b: '#7b2cbf', c: '#5c6b7a' };

/**
 * Plot specs per rig kind. `unit` is the channel's unit from the server's channel table;
 * `scale`/`unitShown` convert for display (modal coordinates in mm).
 */
export const LAYOUTS = {
  flexible_arm: [
    { title: 'Hub angle', symbol: 'θ', unit: 'theta', minSpan: 0.01, series: [
      { key: 'theta', label: 'θ measured', color: C.meas },
      { key: 'setpoint', label: 'setpoint', color: C.sp, dash: [6, 4] },
      { key: 'theta_hat', label: 'θ̂ estimate', color: C.est }] },
    { title: 'Mode 1', symbol: 'q₁', unit: 'q1', scale: 1000, unitShown: 'mm', minSpan: 0.1, series: [
      { key: 'q1', label: 'q₁ from strain', color: C.meas },
      { key: 'q1_hat', label: 'q̂₁ estimate', color: C.est }] },
    { title: 'Mode 2', symbol: 'q₂', unit: 'q2', scale: 1000, unitShown: 'mm', minSpan: 0.02, series: [
      { key: 'q2', label: 'q₂ from strain', color: C.meas },
      { key: 'q2_hat', label: 'q̂₂ estimate', color: C.est }] },
    { title: 'Hub torque', symbol: 'τ', unit: 'torque', minSpan: 0.05, series: [
      { key: 'torque', label: 'τ command', color: C.b }] },
  ],
  scara: [
    { title: 'Joint 1', symbol: 'θ₁', unit: 'theta1', minSpan: 0.01, series: [
      { key: 'theta1', label: 'θ₁', color: C.meas },
      { key: 'sp_theta1', label: 'setpoint', color: C.sp, dash: [6, 4] }] },
    { title: 'Joint 2', symbol: 'θ₂', unit: 'theta2', minSpan: 0.01, series: [
      { key: 'theta2', label: 'θ₂', color: C.meas },
      { key: 'sp_theta2', label: 'setpoint', color: C.sp, dash: [6, 4] }] },
    { title: 'Joint 3 (quill)', symbol: 'd₃', unit: 'd3', scale: 1000, unitShown: 'mm', minSpan: 1, series: [
      { key: 'd3', label: 'd₃', color: C.meas },
      { key: 'sp_d3', label: 'setpoint', color: C.sp, dash: [6, 4] }] },
    { title: 'Joint torques', symbol: 'τ', unit: 'tau1', minSpan: 0.5, series: [
      { key: 'tau1', label: 'τ₁', color: C.b },
      { key: 'tau2', label: 'τ₂', color: C.c }] },
  ],
};

/** The channels the plots need (the stream is asked for these only). */
export function plotChannels(kind) {
  return [...new Set(LAYOUTS[kind].flatMap((p) => p.series.map((s) => s.key)))];
}

export class TelemetryCharts {
  /**
   * @param {HTMLElement} parent
   * @param {string} kind rig kind
   * @param {Record<string, string>} units channel → unit (from the stream's hello or GET /api/rigs)
   * @param {{windowS?: number}} [opts]
   */
  constructor(parent, kind, units, opts = {}) {
    this.kind = kind;
    this.el = document.createElement('div');
    this.el.className = 'charts';
    parent.append(this.el);
    this.link = new TimeLink();        // the four plots zoom together and share the time cursor
    this.charts = LAYOUTS[kind].map((p) => new StripChart(this.el, {
      link: this.link,
      title: p.title,
      yLabel: `${p.symbol} (${p.unitShown ?? units[p.unit] ?? '?'})`,
      minSpan: p.minSpan,
      windowS: opts.windowS ?? 10,
      series: p.series.map((s) => ({ ...s, scale: p.scale })),
    }));
  }

  /** @param {Record<string, (number|null)[]>} samples one telemetry message's columns */
  push(samples) { for (const c of this.charts) c.push(samples); }

  clear() { for (const c of this.charts) c.clear(); }

  /** For tests and the benchmark: what each plot holds right now. */
  stats() {
    return this.charts.map((c) => ({
      title: c.spec.title, points: c.u.data[0]?.length ?? 0, received: c.received,
      tLast: c.tLast, last: c.last(),
    }));
  }

  destroy() { for (const c of this.charts) c.destroy(); this.el.remove(); }
}
