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

/**
 * Shared view state of a group of plots on one time axis (MATLAB's linkaxes, PlotJuggler's
 * shared cursor): one zoom range of x and one time cursor. Every plot of a page that shows the
 * same clock joins the page's link; pages listen to move their own playhead (the 3D view).
 */
export class TimeLink {
  constructor() {
    /** @type {[number, number] | null} x range shown (null: everything) */
    this.zoom = null;
    /** @type {number | null} the time cursor (x units), null: none */
    this.cursor = null;
    this.plots = new Set();
    this.fns = new Set();
  }

  /** @param {(what: 'zoom'|'cursor', value: any, src: any) => void} fn @returns {() => void} unsubscribe */
  on(fn) { this.fns.add(fn); return () => this.fns.delete(fn); }

  /** @param {[number, number] | null} range @param {any} [src] who asked (listeners may ignore their own) */
  setZoom(range, src) {
    this.zoom = range && range[1] > range[0] ? [range[0], range[1]] : null;
    for (const p of this.plots) p.applyView();
    for (const fn of this.fns) fn('zoom', this.zoom, src);
  }

  /** @param {number | null} t @param {any} [src] */
  setCursor(t, src) {
    this.cursor = t == null || !Number.isFinite(t) ? null : t;
    for (const p of this.plots) p.positionCursor();
    for (const fn of this.fns) fn('cursor', this.cursor, src);
  }
}

/** Index of the sample of sorted `x` nearest to `t` (−1 if empty). */
export function nearestIndex(x, t) {
  const n = x.length;
  if (!n) return -1;
  let lo = 0;
  let hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (x[mid] < t) lo = mid; else hi = mid;
  }
  return Math.abs(x[lo] - t) <= Math.abs(x[hi] - t) ? lo : hi;
}

export class Plot {
  /**
   * Drag across a plot to zoom its x axis, double-click (or `0`) to reset; click to put the time
   * cursor; with the plot focused the arrow keys move the cursor by one sample (Shift: a step, a
   * twentieth of the span shown), `+`/`-` zoom about it, Home/End go to the ends. Plots that share a
   * `link` (spec.link) zoom together and share the cursor.
   * @param {HTMLElement} parent @param {PlotSpec & {link?: TimeLink}} spec
   */
  constructor(parent, spec) {
    this.spec = spec;
    this.el = document.createElement('figure');
    this.el.className = 'plot';
    this.el.tabIndex = 0;
    this.el.setAttribute('aria-label', `${spec.title}: drag to zoom, double-click to reset, click for the time cursor; `
      + 'arrow keys move it by a sample, with Shift by a step');
    const cap = document.createElement('figcaption');
    cap.className = 'plot-title';
    this.titleEl = document.createElement('span');
    this.titleEl.textContent = spec.title;
    this.readout = document.createElement('span');
    this.readout.className = 'plot-readout';
    this.cursorOut = document.createElement('span');
    this.cursorOut.className = 'plot-cursor-readout';
    cap.append(this.titleEl, this.readout, this.cursorOut);
    this.box = document.createElement('div');
    this.box.className = 'plot-box';
    this.el.append(cap, this.box);
    parent.append(this.el);
    this._yRange = [-1, 1];
    this._xRange = null;
    this._scaled = null;
    /** a y value the range must include on both signs (a noise band ±b), display units */
    this.includeY = 0;
    this.link = spec.link ?? new TimeLink();
    this.link.plots.add(this);
    this.xName = (spec.xLabel ?? 't (s)').replace(/\s*\(.*$/, '');
    this.xUnit = ((spec.xLabel ?? 't (s)').match(/\(([^)]*)\)/) || [])[1] ?? '';
    const axis = (label) => ({
      label, stroke: '#1d2430', labelSize: 18, size: 48, labelFont: '600 12px system-ui, sans-serif',
      font: '11px system-ui, sans-serif', grid: { stroke: '#e3e7ee', width: 1 }, ticks: { stroke: '#c9d0da' },
    });
    const opts = {
      width: Math.max(200, parent.clientWidth || 400),
      height: spec.height ?? 190,
      pxAlign: 1,
      legend: { show: true, live: false },
      // drag selects an x range; we zoom (setScale: false) so the zoom goes through the link
      cursor: { drag: { x: true, y: false, setScale: false }, points: { show: false } },
      scales: {
        x: { time: false, range: (u, lo, hi) => this.link.zoom ?? this._xRange ?? [lo, hi] },
        y: { range: () => this._yRange },
      },
      axes: [axis(spec.xLabel ?? 't (s)'), { ...axis(spec.yLabel), size: 58 }],
      series: [{ label: spec.xLabel ?? 't (s)' }, ...spec.series.map((s) => ({
        label: s.label, stroke: s.color, width: s.width ?? 1, dash: s.dash, points: { show: false },
      }))],
      hooks: {
        setSelect: [(u) => {
          const { left, width } = u.select;
          if (width > 3) this.link.setZoom([u.posToVal(left, 'x'), u.posToVal(left + width, 'x')], this);
          if (width > 0) u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
        }],
        setScale: [(u, key) => { if (key === 'x') this.positionCursor(); }],
        setSize: [() => this.positionCursor()],
      },
    };
    this.u = new uPlot(opts, [[], ...spec.series.map(() => [])], this.box);
    this.cursorEl = document.createElement('div');
    this.cursorEl.className = 'plot-cursor';
    this.cursorEl.hidden = true;
    this.u.over.append(this.cursorEl);
    this._wire();
    this._ro = new ResizeObserver(() => {
      const w = this.box.clientWidth;
      if (w > 0 && Math.abs(w - this.u.width) > 2) this.u.setSize({ width: w, height: this.u.height });
    });
    this._ro.observe(this.box);
  }

  _wire() {
    const over = this.u.over;
    let downX = null;
    over.addEventListener('mousedown', (e) => { downX = e.clientX; });
    over.addEventListener('click', (e) => {
      if (downX != null && Math.abs(e.clientX - downX) > 3) return;    // the end of a drag, not a click
      const x = e.clientX - over.getBoundingClientRect().left;
      this.link.setCursor(this.snap(this.u.posToVal(x, 'x')), this);
      this.el.focus({ preventScroll: true });
    });
    over.addEventListener('dblclick', () => this.link.setZoom(null, this));
    this.el.addEventListener('keydown', (e) => this.key(e));
  }

  /** The x range shown now. */
  view() {
    const s = this.u.scales.x;
    return this.link.zoom ?? this._xRange ?? [s.min ?? 0, s.max ?? 1];
  }

  /** `t` moved to the nearest sample this plot holds. */
  snap(t) {
    const x = this.u.data[0];
    const i = nearestIndex(x, t);
    return i < 0 ? t : x[i];
  }

  key(e) {
    if (e.altKey || e.ctrlKey || e.metaKey) return;
    const [a, b] = this.view();
    const x = this.u.data[0];
    const cur = this.link.cursor ?? (a + b) / 2;
    let t = null;
    if (e.key === 'ArrowLeft' || e.key === 'ArrowRight') {
      const dir = e.key === 'ArrowRight' ? 1 : -1;
      if (e.shiftKey || !x.length) t = cur + dir * (b - a) / 20;
      else {
        let i = nearestIndex(x, cur);
        if (this.link.cursor != null) i = Math.max(0, Math.min(x.length - 1, i + dir));
        t = x[i];
      }
    } else if (e.key === 'Home') t = x.length ? x[Math.max(0, nearestIndex(x, a))] : a;
    else if (e.key === 'End') t = x.length ? x[Math.max(0, nearestIndex(x, b))] : b;
    else if (e.key === '+' || e.key === '=' || e.key === '-') {
      const k = e.key === '-' ? 2 : 0.5;
      const c = Math.min(b, Math.max(a, cur));
      const full = this._xRange;
      let r = [c - (c - a) * k, c + (b - c) * k];
      if (full && r[0] <= full[0] && r[1] >= full[1]) r = null;
      this.link.setZoom(r, this);
      e.preventDefault();
      return;
    } else if (e.key === '0') { this.link.setZoom(null, this); e.preventDefault(); return; }
    else return;
    e.preventDefault();
    if (this.link.zoom && (t < a || t > b)) {          // keep the cursor in view: pan the zoom
      const w = b - a;
      this.link.setZoom(t < a ? [t, t + w] : [t - w, t], this);
    }
    this.link.setCursor(t, this);
  }

  /** Place the cursor line and write the values under it. */
  positionCursor() {
    const t = this.link.cursor;
    const [a, b] = this.view();
    if (t == null || !(t >= a && t <= b)) {
      this.cursorEl.hidden = true;
      this.cursorOut.textContent = '';
      return;
    }
    this.cursorEl.hidden = false;
    this.cursorEl.style.left = `${this.u.valToPos(t, 'x')}px`;
    const x = this.u.data[0];
    const i = nearestIndex(x, t);
    const vals = i < 0 ? [] : this.spec.series.map((s, j) => {
      const v = this.u.data[j + 1]?.[i];
      return v == null || !Number.isFinite(v) ? null : `${s.label} ${fmt(v)}`;
    }).filter(Boolean);
    this.cursorOut.textContent = `${this.xName} = ${fmt(t)}${this.xUnit ? ` ${this.xUnit}` : ''}${vals.length ? `: ${vals.join(' · ')}` : ''}`;
  }

  /**
   * Static data: x and one array per series, in display units already scaled by the caller
   * or scaled here with each series' `scale`. A null (or NaN) value is a gap: the line breaks there.
   * @param {ArrayLike<number>} x @param {ArrayLike<number|null>[]} ys
   */
  setData(x, ys) {
    const scaled = ys.map((y, j) => {
      const k = this.spec.series[j].scale ?? 1;
      if (!y) return [];
      let gaps = false;
      for (let i = 0; i < y.length; i++) if (y[i] == null || Number.isNaN(y[i])) { gaps = true; break; }
      if (k === 1 && !gaps) return y;
      const out = gaps ? new Array(y.length) : new Float64Array(y.length);
      for (let i = 0; i < y.length; i++) out[i] = y[i] == null || Number.isNaN(y[i]) ? null : y[i] * k;
      return out;
    });
    this._xRange = x.length ? [x[0], x[x.length - 1]] : null;
    this._scaled = scaled;
    this._fitY(x);
    this.u.setData([x, ...scaled]);
    this.positionCursor();
  }

  /** y range over the samples in view (the zoom), with the band ±includeY. */
  _fitY(x) {
    if (!this._scaled) return;
    let i0 = 0;
    let i1 = x.length;
    if (this.link.zoom && x.length) {
      i0 = Math.max(0, nearestIndex(x, this.link.zoom[0]) - 1);
      i1 = Math.min(x.length, nearestIndex(x, this.link.zoom[1]) + 2);
    }
    let [lo, hi] = yRange(this._scaled, i0, i1, this.spec.minSpan ?? 0, this.u.series);
    if (this.includeY > 0) { lo = Math.min(lo, -1.2 * this.includeY); hi = Math.max(hi, 1.2 * this.includeY); }
    this._yRange = [lo, hi];
  }

  /** Redraw for a new zoom (the link calls this). */
  applyView() {
    const x = this.u.data[0];
    this._fitY(x);
    const [a, b] = this.view();
    this.u.setScale('x', { min: a, max: b });
    this.positionCursor();
  }

  destroy() {
    this._ro.disconnect();
    this.link.plots.delete(this);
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
    this.outX = new Float64Array(3 * (this.nb + 1));
    // plain arrays: uPlot breaks a line at null (a gap), which a typed array cannot hold
    this.outY = spec.series.map(() => new Array(3 * (this.nb + 1)).fill(null));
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
    const zoom = this.link.zoom;
    let n = 0;
    let lo = Infinity;
    let hi = -Infinity;
    let gap = false;
    const shown = this.spec.series.map((_, j) => this.u.series[j + 1]?.show !== false);
    const outX = this.outX;
    for (let b = bLast - this.nb + 1; b <= bLast; b++) {
      const slot = ((b % size) + size) % size;
      if (this.bIndex[slot] !== b) { gap = n > 0; continue; }   // no sample in this bucket
      if (gap) {                                   // a stretch without samples: a null point breaks the line
        outX[n] = (b - 0.5) * this.dt;
        for (let j = 0; j < this.outY.length; j++) this.outY[j][n] = null;
        n += 1;
        gap = false;
      }
      outX[n] = b * this.dt;
      outX[n + 1] = (b + 0.5) * this.dt;
      const inView = !zoom || (outX[n + 1] >= zoom[0] && outX[n] <= zoom[1]);
      for (let j = 0; j < this.outY.length; j++) {
        const y = this.outY[j];
        if (!this.bSeen[j][slot]) { y[n] = null; y[n + 1] = null; continue; }
        const mn = this.bMin[j][slot];
        const mx = this.bMax[j][slot];
        if (this.bFirstIsMin[j][slot]) { y[n] = mn; y[n + 1] = mx; } else { y[n] = mx; y[n + 1] = mn; }
        if (shown[j] && inView) { if (mn < lo) lo = mn; if (mx > hi) hi = mx; }
      }
      n += 2;
    }
    this._xRange = [this.tLast - this.windowS, this.tLast];
    this._yRange = padRange(lo, hi, this.spec.minSpan ?? 0);
    this.u.setData([outX.slice(0, n), ...this.outY.map((y) => y.slice(0, n))], true);
    this.positionCursor();
    const now = performance.now();
    if (now - this._lastReadout > 250) {
      this._lastReadout = now;
      const last = this.last();
      this.readout.textContent = (zoom ? 'held (double-click to follow) · ' : '') + this.spec.series
        .filter((s) => Number.isFinite(last[s.key]))
        .map((s) => `${s.label} ${fmt(last[s.key])}`).join(' · ');
    }
  }

  applyView() { requestDraw(this); }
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
