// Static x–y plots on uPlot for results that are not time series: spectra and Bode plots
// (logarithmic frequency axis), decay lines (logarithmic amplitude), mode shapes (points with
// ± error bars over a model curve), friction against speed (scattered points and a curve).
// Each series brings its own x; they are merged onto one sorted x (null where a series has
// no point), so a measured scatter and a model curve share a plot. Axes carry their units.

import uPlot from '../vendor/uplot/uPlot.esm.js';

/**
 * @typedef {object} XYSeries
 * @property {string} label
 * @property {string} color
 * @property {'line'|'points'} [kind]   default 'line'
 * @property {number[]} [dash]
 * @property {number} [width]          line width (px), default 1.25
 * @property {number} [size]           point size (px), default 6
 */

/**
 * @typedef {object} XYSpec
 * @property {string} title
 * @property {string} xLabel          with its unit, e.g. "f (Hz)"
 * @property {string} yLabel          with its unit, e.g. "strain amplitude (dB re 1)"
 * @property {XYSeries[]} series
 * @property {boolean} [xLog]
 * @property {boolean} [yLog]
 * @property {[number, number]} [yRange]  fixed y range (e.g. coherence 0–1)
 * @property {number[]} [yTicks]          fixed y ticks (e.g. the phase's multiples of 90°)
 * @property {number} [height]        px, default 230
 * @property {string} [caption]       a line under the title (e.g. the MAC)
 */

/**
 * @typedef {object} XYData
 * @property {ArrayLike<number>} x
 * @property {ArrayLike<number|null>} y
 * @property {ArrayLike<number|null>} [err]   ± half-widths for error bars (points)
 */

/** @typedef {{x: number, label: string, color?: string}} Marker  a vertical line with a label */

const AXIS = {
  stroke: '#1d2430', labelSize: 18, labelFont: '600 12px system-ui, sans-serif',
  font: '11px system-ui, sans-serif', grid: { stroke: '#e3e7ee', width: 1 }, ticks: { stroke: '#c9d0da' },
};

/** Tick labels that stay readable for small and large values (uPlot's default rounds 2e-5 to 0). */
function ticks(u, splits) {
  return splits.map((v) => {
    if (v == null) return null;
    const a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(a >= 1e5 ? 0 : 1).replace('e+', 'e');
    return String(Number(v.toPrecision(6)));
  });
}

export class XYPlot {
  /** @param {HTMLElement} parent @param {XYSpec} spec */
  constructor(parent, spec) {
    this.spec = spec;
    /** @type {Marker[]} */
    this.markers = [];
    this.errs = [];
    this.el = document.createElement('figure');
    this.el.className = 'plot xyplot';
    const cap = document.createElement('figcaption');
    cap.className = 'plot-title';
    const t = document.createElement('span');
    t.textContent = spec.title;
    this.captionEl = document.createElement('span');
    this.captionEl.className = 'plot-readout';
    this.captionEl.textContent = spec.caption ?? '';
    cap.append(t, this.captionEl);
    this.box = document.createElement('div');
    this.box.className = 'plot-box';
    this.el.append(cap, this.box);
    parent.append(this.el);
    const yScale = spec.yLog ? { distr: 3, log: 10 } : {};
    if (spec.yRange) yScale.range = () => spec.yRange;
    const opts = {
      width: Math.max(220, parent.clientWidth || 420),
      height: spec.height ?? 230,
      pxAlign: 1,
      legend: { show: true, live: false },
      cursor: { drag: { x: false, y: false }, points: { show: false } },
      scales: { x: { time: false, ...(spec.xLog ? { distr: 3, log: 10 } : {}) }, y: yScale },
      axes: [{ ...AXIS, label: spec.xLabel, size: 44, values: ticks },
        { ...AXIS, label: spec.yLabel, size: 62, values: ticks, ...(spec.yTicks ? { splits: () => spec.yTicks } : {}) }],
      series: [{ label: spec.xLabel }, ...spec.series.map((s) => (s.kind === 'points'
        ? { label: s.label, stroke: s.color, width: 0, paths: () => null, spanGaps: false,
          points: { show: true, size: s.size ?? 6, stroke: s.color, fill: s.color, width: 1 } }
        : { label: s.label, stroke: s.color, width: s.width ?? 1.25, dash: s.dash, spanGaps: false,
          points: { show: false } }))],
      hooks: { draw: [(u) => this._overlay(u)] },
    };
    this.u = new uPlot(opts, [[], ...spec.series.map(() => [])], this.box);
    this._ro = new ResizeObserver(() => {
      const w = this.box.clientWidth;
      if (w > 0 && Math.abs(w - this.u.width) > 2) this.u.setSize({ width: w, height: this.u.height });
    });
    this._ro.observe(this.box);
  }

  /**
   * @param {(XYData|null)[]} data one entry per series (null: nothing to draw)
   * @param {{markers?: Marker[], caption?: string}} [opts]
   */
  setData(data, opts = {}) {
    const { xLog, yLog } = this.spec;
    const keep = (v, log) => v != null && Number.isFinite(v) && (!log || v > 0);
    const xs = new Set();
    for (const d of data) if (d) for (let i = 0; i < d.x.length; i++) if (keep(d.x[i], xLog)) xs.add(d.x[i]);
    const x = Float64Array.from(xs).sort();
    const index = new Map();
    x.forEach((v, i) => index.set(v, i));
    this.errs = [];
    // undefined: this series has no sample at that x (the line runs on); null: a gap in it
    const ys = data.map((d, j) => {
      const y = new Array(x.length).fill(undefined);
      const e = d?.err ? new Array(x.length).fill(null) : null;
      if (d) {
        for (let i = 0; i < d.x.length; i++) {
          if (!keep(d.x[i], xLog)) continue;
          const k = index.get(d.x[i]);
          if (!keep(d.y[i], yLog)) { y[k] = null; continue; }
          y[k] = d.y[i];
          if (e) e[k] = d.err[i];
        }
      }
      this.errs[j] = e;
      return y;
    });
    this.markers = opts.markers ?? [];
    if (opts.caption != null) this.captionEl.textContent = opts.caption;
    this.u.setData([x, ...ys]);
  }

  /** Error bars of point series and vertical markers, drawn over the series. */
  _overlay(u) {
    const ctx = u.ctx;
    const dpr = devicePixelRatio || 1;
    ctx.save();
    ctx.lineWidth = dpr;
    this.errs.forEach((e, j) => {
      if (!e || !u.series[j + 1].show) return;
      ctx.strokeStyle = this.spec.series[j].color;
      const xs = u.data[0];
      const ys = u.data[j + 1];
      for (let i = 0; i < xs.length; i++) {
        if (ys[i] == null || e[i] == null || !(e[i] > 0)) continue;   // null or undefined
        const px = u.valToPos(xs[i], 'x', true);
        const lo = u.valToPos(ys[i] - e[i], 'y', true);
        const hi = u.valToPos(ys[i] + e[i], 'y', true);
        ctx.beginPath();
        ctx.moveTo(px, lo); ctx.lineTo(px, hi);
        ctx.moveTo(px - 4 * dpr, lo); ctx.lineTo(px + 4 * dpr, lo);
        ctx.moveTo(px - 4 * dpr, hi); ctx.lineTo(px + 4 * dpr, hi);
        ctx.stroke();
      }
    });
    const top = u.bbox.top;
    const bottom = u.bbox.top + u.bbox.height;
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    ctx.textBaseline = 'top';
    for (const m of this.markers) {
      if (!(m.x >= u.scales.x.min && m.x <= u.scales.x.max)) continue;
      const px = u.valToPos(m.x, 'x', true);
      ctx.strokeStyle = ctx.fillStyle = m.color ?? '#b3141b';
      ctx.setLineDash([4 * dpr, 3 * dpr]);
      ctx.beginPath(); ctx.moveTo(px, top); ctx.lineTo(px, bottom); ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillText(m.label, px + 3 * dpr, top + 2 * dpr);
    }
    ctx.restore();
  }

  destroy() {
    this._ro.disconnect();
    this.u.destroy();
    this.el.remove();
  }
}
