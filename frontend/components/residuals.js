// What is left over: the model's prediction error for one channel in time, its spectrum,
// its autocorrelation and its cross-correlation with the input, each against what a white
// residual independent of the input would give (the 99 % band ±2.58/√n, MATLAB's resid).
// A residual that is only sensor noise stays inside the bands; a missing effect leaves a
// pattern: a peak in the spectrum at a mode, a slow autocorrelation, a correlation with τ.

import { h } from './feedback.js';
import { Plot } from './plot.js';
import { addHooks, shadeHooks } from './curves.js';
import { channel } from './physics.js';

const C = { e: '#7b2cbf', band: '#1a7a34', x: ['#1f5fbf', '#d9480f', '#5c6b7a'] };
const F_RANGES = [[50, '0–50 Hz'], [100, '0–100 Hz'], [200, '0–200 Hz'], [Infinity, 'all']];

/** A horizontal band ±b (display units) drawn under the series: what noise alone would give. */
function bandHooks(b) {
  return {
    drawClear: [(u) => {
      const v = b();
      if (!(v > 0)) return;
      const { ctx, bbox } = u;
      const top = Math.max(bbox.top, u.valToPos(v, 'y', true));
      const bot = Math.min(bbox.top + bbox.height, u.valToPos(-v, 'y', true));
      if (bot <= top) return;
      ctx.save();
      ctx.fillStyle = 'rgba(26, 122, 52, 0.14)';
      ctx.fillRect(bbox.left, top, bbox.width, bot - top);
      ctx.restore();
    }],
  };
}

export class ResidualPanel {
  /**
   * @param {HTMLElement} parent
   * @param {string[]} channels outputs @param {string[]} inputs e.g. ["torque"]
   * @param {number} rateHz sampling rate (lags in ms)
   * @param {import('./plot.js').TimeLink} [link] the page's time axis: the error in time zooms and shares the cursor with it
   */
  constructor(parent, channels, inputs, rateHz, link) {
    this.link = link;
    this.channels = channels;
    this.inputs = inputs;
    this.lagMs = 1000 / (rateHz || 1000);
    this.noise = {};
    this.data = null;
    this.failures = [];
    const id = `res-ch-${Math.random().toString(36).slice(2, 7)}`;
    this.select = h('select', { id, name: 'residual-channel' },
      ...channels.map((c) => h('option', { value: c }, `${channel(c).symbol}: ${channel(c).name}`)));
    this.fsel = h('select', { id: `${id}-f`, name: 'spectrum-range' },
      ...F_RANGES.map(([v, l]) => h('option', { value: String(v), selected: v === 100 }, l)));
    this.overall = h('p', { class: 'residual-verdict', id: 'residual-verdict', 'aria-live': 'polite' });
    this.summary = h('p', { class: 'residual-summary', 'aria-live': 'polite' });
    this.grid = h('div', { class: 'charts' });
    this.el = h('div', { class: 'residuals' },
      h('div', { class: 'row' }, h('label', { for: id }, 'Residual of'), this.select,
        h('label', { for: `${id}-f` }, 'Spectrum'), this.fsel),
      this.overall, this.summary, this.grid);
    parent.append(this.el);
    this.select.addEventListener('change', () => this.build());
    this.fsel.addEventListener('change', () => this.draw());
    this.plots = [];
    this.build();
  }

  /** (Re)make the four plots for the chosen channel. */
  build() {
    for (const p of this.plots) p.destroy();
    const c = this.select.value;
    const info = channel(c);
    const lag = 'lag (ms)';
    const time = new Plot(this.grid, { title: 'Prediction error in time', yLabel: `e ${info.symbol} (${info.unit})`, height: 170, link: this.link,
      series: [{ label: 'measured − model', color: C.e, scale: info.scale }] });
    addHooks(time, shadeHooks(() => this.failures.filter((w) => w.channels?.includes(c)), () => null));
    addHooks(time, bandHooks(() => 3 * (this.noise[c] ?? 0) * info.scale));
    time.readout.textContent = 'green: ±3σ of the sensor noise';
    const spec = new Plot(this.grid, { title: 'Spectrum of the error', xLabel: 'f (Hz)',
      yLabel: `PSD (dB ${info.unit}²/Hz)`, height: 170, series: [{ label: 'residual PSD', color: C.e }] });
    const auto = new Plot(this.grid, { title: 'Autocorrelation of the error', xLabel: lag, yLabel: 'r (–)', height: 170,
      series: [{ label: 'autocorrelation', color: C.e }] });
    const cross = new Plot(this.grid, { title: 'Cross-correlation with the input', xLabel: lag, yLabel: 'r (–)', height: 170,
      series: this.inputs.map((u, i) => ({ label: `with ${channel(u).symbol} (${channel(u).name})`, color: C.x[i % 3] })) });
    for (const p of [auto, cross]) {
      addHooks(p, bandHooks(() => this.data?.correlations?.bound ?? 0));
      p.readout.textContent = 'green: the 99 % band of a white residual';
    }
    time.el.dataset.plot = 'residual-time';
    spec.el.dataset.plot = 'residual-spectrum';
    auto.el.dataset.plot = 'residual-autocorr';
    cross.el.dataset.plot = 'residual-crosscorr';
    this.plots = [time, spec, auto, cross];
    this.draw();
  }

  /**
   * @param {any} series the server's series (t, measured, model, spectrum, correlations)
   * @param {Record<string, number>} noise per-channel sensor noise σ (SI)
   * @param {any} judgement the judgement of the model shown (components/verdict.js): its k-step failure
   *   windows are shaded, its `residuals` say white or not — the panel judges nothing itself
   */
  update(series, noise, judgement) {
    this.data = series;
    this.noise = noise || {};
    this.judgement = judgement;
    this.failures = judgement?.failures || [];
    this.draw();
  }

  draw() {
    const s = this.data;
    if (!s) return;
    const c = this.select.value;
    const info = channel(c);
    const [time, spec, auto, cross] = this.plots;
    const m = s.measured[c];
    const y = s.model[c];
    const e = new Float64Array(m.length);
    for (let i = 0; i < m.length; i++) e[i] = m[i] - y[i];
    time.includeY = 3 * (this.noise[c] ?? 0) * info.scale;
    time.setData(s.t, [e]);

    const fmax = Number(this.fsel.value);
    const f = s.spectrum.f;
    const n = f.findIndex((v) => v > fmax);
    const end = n < 0 ? f.length : n;
    const k2 = info.scale * info.scale;
    const psd = s.spectrum.psd[c];
    const db = new Float64Array(end);
    for (let i = 0; i < end; i++) db[i] = 10 * Math.log10(Math.max(psd[i] * k2, 1e-30));
    spec.setData(f.slice(0, end), [db]);

    const cor = s.correlations;
    const lagsPos = cor.auto[c].map((_, i) => i * this.lagMs);
    auto.includeY = cor.bound;
    auto.setData(lagsPos, [cor.auto[c]]);
    const lags = cor.lags.map((l) => l * this.lagMs);
    cross.includeY = cor.bound;
    cross.setData(lags, this.inputs.map((u) => cor.cross[c][u] ?? []));

    const all = this.judgement?.residuals ?? cor.summary ?? {};
    const bad = Object.entries(all).filter(([, v]) => !v.white || !v.independent_of_input).map(([k]) => channel(k).symbol);
    this.overall.textContent = bad.length
      ? `Not what noise alone leaves: the residual of ${bad.join(', ')} has a pattern the model misses (a pattern in time larger than half the noise, or one that follows the input).`
      : 'Every channel\'s residual is white and independent of the input, as sensor noise is.';
    this.overall.dataset.white = String(!bad.length);
    const sm = all[c];
    if (sm) {
      // the judgement's words: a band test that fails on a pattern smaller than half the noise is no model error
      const size = (r) => (r == null ? '' : `, the predictable part ${r.toFixed(2)}× the noise`);
      this.summary.textContent = `${info.symbol}: ${sm.white ? 'white, as sensor noise is' : 'not white: the error is correlated in time, a pattern the model misses'}`
        + ` (${Math.round(100 * sm.autocorr_outside_band)} % of the autocorrelations outside the band${size(sm.pattern_ratio)}); `
        + `${sm.independent_of_input ? 'independent of the input' : 'correlated with the input: the model answers the command wrongly'}`
        + ` (${Math.round(100 * sm.crosscorr_outside_band)} % outside${size(sm.input_ratio)}).`;
      this.summary.dataset.white = String(sm.white);
    }
  }

  destroy() { for (const p of this.plots) p.destroy(); this.el.remove(); }
}
