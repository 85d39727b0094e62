// Time-series plots on uPlot: a StripChart that streams 1 kHz telemetry into a sliding
// window (no allocation per message, one redraw per animation frame at most) and a
// static Plot for recorded data (replay overview, comparison, later the analysis page).
// Every axis is labelled with its unit.

import uPlot from '../vendor/uplot/uPlot.esm.js';

/**
 * @typedef {object} SeriesSpec
 * @property {string} key      column name in the samples (e.g. "theta")
 * @property {string} label    legend text (e.g. "θ measured")
 * @property {string} color
 * @property {number} [scale]  displayed = value × scale (e.g. 1000 for m → mm)
 * @property {number[]} [dash]
 * @property {number} [width]  px; streaming plots keep 1: wider lines rasterise several times slower
 */

/**
 * @typedef {object} PlotSpec
 * @property {string} title
 * @property {string} yLabel   with its unit, e.g. "θ (rad)"
 * @property {string} [xLabel] default "t (s)"
 * @property {SeriesSpec[]} series
 * @property {number} [minSpan] smallest y range shown (display units), so noise is not blown up
 * @property {number} [height]  px
 */

/** Plots redraw at most this often (ms): 30 Hz looks continuous and halves the raster work of 60. */
export const REDRAW_MS = 1000 / 30;
const dirty = new Set();
let framePending = false;
let lastDraw = 0;

/** Redraw `plot` at a coming animation frame (once, however often it is asked; ≤ 30 Hz). */
export function requestDraw(plot) {
  dirty.add(plot);
  if (!framePending) {
    framePending = true;
    requestAnimationFrame(function frame(now) {
      if (now - lastDraw < REDRAW_MS - 2) { requestAnimationFrame(frame); return; }
      lastDraw = now;
      framePending = false;
      const items = [...dirty];
      dirty.clear();
      for (const p of items) p.draw();
    });
  }
}

export class Plot {
  /** @param {HTMLElement} parent @param {PlotSpec} spec */
  constructor(parent, spec) {
    this.spec = spec;
    this.el = document.createElement('figure');
    this.el.className = 'plot';
    const cap = document.createElement('figcaption');
    cap.className = 'plot-title';
    this.titleEl = document.createElement('span');
    this.titleEl.textContent = spec.title;
    this.readout = document.createElement('span');
    this.readout.className = 'plot-readout';
    cap.append(this.titleEl, this.readout);
    this.box = document.createElement('div');
    this.box.className = 'plot-box';
    this.el.append(cap, this.box);
    parent.append(this.el);
    this._yRange = [-1, 1];
    this._xRange = null;
    const axis = (label) => ({
      label, stroke: '#1d2430', labelSize: 18, size: 48, labelFont: '600 12px system-ui, sans-serif',
      font: '11px system-ui, sans-serif', grid: { stroke: '#e3e7ee', width: 1 }, ticks: { stroke: '#c9d0da' },
    });
    const opts = {
      width: Math.max(200, parent.clientWidth || 400),
      height: spec.height ?? 190,
      pxAlign: 1,
      legend: { show: true, live: false },
      cursor: { drag: { x: false, y: false }, points: { show: false } },
      scales: {
        x: { time: false, range: (u, lo, hi) => this._xRange ?? [lo, hi] },
        y: { range: () => this._yRange },
      },
      axes: [axis(spec.xLabel ?? 't (s)'), { ...axis(spec.yLabel), size: 58 }],
      series: [{ label: spec.xLabel ?? 't (s)' }, ...spec.series.map((s) => ({
        label: s.label, stroke: s.color, width: s.width ?? 1, dash: s.dash, points: { show: false },
      }))],
    };
    this.u = new uPlot(opts, [[], ...spec.series.map(() => [])], this.box);
    this._ro = new ResizeObserver(() => {
      const w = this.box.clientWidth;
      if (w > 0 && Math.abs(w - this.u.width) > 2) this.u.setSize({ width: w, height: this.u.height });
    });
    this._ro.observe(this.box);
  }

  /**
   * Static data: x and one array per series, in display units already scaled by the caller
   * or scaled here with each series' `scale`.
   * @param {ArrayLike<number>} x @param {ArrayLike<number>[]} ys
   */
  setData(x, ys) {
    const scaled = ys.map((y, j) => {
      const k = this.spec.series[j].scale ?? 1;
      if (k === 1 || !y) return y ?? [];
      const out = new Float64Array(y.length);
      for (let i = 0; i < y.length; i++) out[i] = y[i] == null ? NaN : y[i] * k;
      return out;
    });
    this._xRange = x.length ? [x[0], x[x.length - 1]] : null;
    this._yRange = yRange(scaled, 0, x.length, this.spec.minSpan ?? 0, this.u.series);
    this.u.setData([x, ...scaled]);
  }

  destroy() {
    this._ro.disconnect();
    dirty.delete(this);
    this.u.destroy();
    this.el.remove();
  }

  draw() {}
}

export class StripChart extends Plot {
  /**
   * A sliding window of the last `windowS` seconds, kept as min/max per time bucket: each
   * sample updates one bucket (O(1)), a redraw costs O(buckets) whatever the sample rate,
   * and the drawn line is the same as the raw one at the plot's resolution (two points per
   * bucket, min and max, in the order they occurred).
   * @param {HTMLElement} parent @param {PlotSpec & {windowS?: number, buckets?: number}} spec
   */
  constructor(parent, spec) {
    super(parent, spec);
    this.windowS = spec.windowS ?? 10;
    this.nb = spec.buckets ?? 400;                  // 2 points each: about one per pixel of the plot
    this.dt = this.windowS / this.nb;
    const ns = spec.series.length;
    const ring = () => new Float64Array(this.nb + 1);
    this.bIndex = new Float64Array(this.nb + 1).fill(NaN);   // absolute bucket number held in each slot
    this.bMin = spec.series.map(ring);
    this.bMax = spec.series.map(ring);
    this.bFirstIsMin = spec.series.map(() => new Uint8Array(this.nb + 1));
    this.bSeen = spec.series.map(() => new Uint8Array(this.nb + 1));
    this.outX = new Float64Array(2 * (this.nb + 1));
    this.outY = spec.series.map(() => new Float64Array(2 * (this.nb + 1)));
    this.lastValues = new Float64Array(ns).fill(NaN);
    this.tLast = null;
    this.received = 0;
    this._lastReadout = 0;
  }

  /** Append column-wise samples ({t: [...], theta: [...], ...}; null → gap). */
  push(samples) {
    const t = samples.t;
    if (!t || !t.length) return;
    const cols = this.spec.series.map((s) => samples[s.key]);
    const scales = this.spec.series.map((s) => s.scale ?? 1);
    const size = this.nb + 1;
    for (let i = 0; i < t.length; i++) {
      const b = Math.floor(t[i] / this.dt);
      const slot = ((b % size) + size) % size;
      if (this.bIndex[slot] !== b) {                 // a new bucket: forget what the slot held
        this.bIndex[slot] = b;
        for (let j = 0; j < cols.length; j++) this.bSeen[j][slot] = 0;
      }
      for (let j = 0; j < cols.length; j++) {
        const raw = cols[j] ? cols[j][i] : null;
        if (raw == null) continue;
        const v = raw * scales[j];
        this.lastValues[j] = v;
        if (!this.bSeen[j][slot]) {
          this.bSeen[j][slot] = 1;
          this.bMin[j][slot] = v;
          this.bMax[j][slot] = v;
          this.bFirstIsMin[j][slot] = 1;
        } else if (v < this.bMin[j][slot]) {
          this.bMin[j][slot] = v;
          this.bFirstIsMin[j][slot] = 0;           // the max came first, the min later
        } else if (v > this.bMax[j][slot]) {
          this.bMax[j][slot] = v;
          this.bFirstIsMin[j][slot] = 1;
        }
      }
    }
    if (this.tLast === null || t[t.length - 1] >= this.tLast) this.tLast = t[t.length - 1];
    this.received += t.length;
    requestDraw(this);
  }

  clear() {
    this.bIndex.fill(NaN);
    this.lastValues.fill(NaN);
    this.tLast = null;
    this.u.setData([[], ...this.spec.series.map(() => [])]);
  }

  /** The newest value of each series (display units). */
  last() {
    const out = {};
    if (this.tLast === null) return out;
    this.spec.series.forEach((s, j) => { out[s.key] = this.lastValues[j]; });
    return out;
  }

  draw() {
    if (this.tLast === null) return;
    const size = this.nb + 1;
    const bLast = Math.floor(this.tLast / this.dt);
    let n = 0;
    let lo = Infinity;
    let hi = -Infinity;
    const shown = this.spec.series.map((_, j) => this.u.series[j + 1]?.show !== false);
    for (let b = bLast - this.nb + 1; b <= bLast; b++) {
      const slot = ((b % size) + size) % size;
      if (this.bIndex[slot] !== b) continue;
      this.outX[n] = b * this.dt;
      this.outX[n + 1] = (b + 0.5) * this.dt;
      for (let j = 0; j < this.outY.length; j++) {
        const y = this.outY[j];
        if (!this.bSeen[j][slot]) { y[n] = NaN; y[n + 1] = NaN; continue; }
        const mn = this.bMin[j][slot];
        const mx = this.bMax[j][slot];
        if (this.bFirstIsMin[j][slot]) { y[n] = mn; y[n + 1] = mx; } else { y[n] = mx; y[n + 1] = mn; }
        if (shown[j]) { if (mn < lo) lo = mn; if (mx > hi) hi = mx; }
      }
      n += 2;
    }
    this._xRange = [this.tLast - this.windowS, this.tLast];
    this._yRange = padRange(lo, hi, this.spec.minSpan ?? 0);
    this.u.setData([this.outX.subarray(0, n), ...this.outY.map((y) => y.subarray(0, n))], true);
    const now = performance.now();
    if (now - this._lastReadout > 250) {
      this._lastReadout = now;
      const last = this.last();
      this.readout.textContent = this.spec.series
        .filter((s) => Number.isFinite(last[s.key]))
        .map((s) => `${s.label} ${fmt(last[s.key])}`).join(' · ');
    }
  }
}

function fmt(v) {
  const a = Math.abs(v);
  return a !== 0 && (a < 1e-3 || a >= 1e5) ? v.toExponential(2) : v.toFixed(a < 1 ? 4 : a < 100 ? 3 : 1);
}

/** y range over the shown series, NaN ignored, 5 % padding, at least minSpan wide. */
function yRange(ys, i0, i1, minSpan, uSeries) {
  let lo = Infinity;
  let hi = -Infinity;
  ys.forEach((y, j) => {
    if (uSeries && uSeries[j + 1] && uSeries[j + 1].show === false) return;
    for (let i = i0; i < i1 && i < y.length; i++) {
      const v = y[i];
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  });
  return padRange(lo, hi, minSpan);
}

function padRange(lo, hi, minSpan) {
  if (!(lo <= hi)) return [-1, 1];
  let span = hi - lo;
  if (span < minSpan) { const c = (hi + lo) / 2; lo = c - minSpan / 2; hi = c + minSpan / 2; span = minSpan; }
  if (span === 0) { span = Math.abs(hi) || 1; }
  return [lo - 0.05 * span, hi + 0.05 * span];
}
