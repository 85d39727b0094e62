// Free vibration on the characterise page: the strain spectra with their noise floors and the
// identified peaks, the decay lines behind the logarithmic decrement, and the measured mode
// shapes (curvature at the gauges, ± sd) over the model's (docs/identify.md, "free").

import { channel } from './physics.js';
import { XYPlot } from './xyplot.js';

export const GAUGE_COLORS = ['#1f5fbf', '#d9480f', '#1a8a3a', '#7b2cbf', '#5c6b7a', '#a61e4d'];

/** Subscript digits for labels: ε₁, f₂ … */
export function sub(n) {
  return String(n).replace(/\d/g, (d) => '₀₁₂₃₄₅₆₇₈₉'[Number(d)]);
}

/** "eps2" → "ε₂ (strain at gauge 2)", from the one label table (physics.js) */
export function channelLabel(name) {
  if (name === 'theta_rate') return 'Δθ/h (hub rate from the encoder)';
  const c = channel(name);
  return c.name === name ? name : `${c.symbol} (${c.name})`;
}

/**
 * The spectrum of every strain channel (dB of strain amplitude over a log frequency axis),
 * each gauge's noise floor dashed, a red line at each identified frequency.
 * @param {HTMLElement} parent @param {any} free the `free` section of an identification
 * @returns {XYPlot}
 */
export function spectrumPlot(parent, free) {
  const sp = free.spectrum;
  const names = Object.keys(sp.channels);
  const series = [];
  const data = [];
  const f = sp.f_hz;
  names.forEach((n, i) => {
    series.push({ label: channelLabel(n), color: GAUGE_COLORS[i % GAUGE_COLORS.length] });
    data.push({ x: f, y: sp.channels[n] });
  });
  names.forEach((n, i) => {
    const floor = sp.noise_floor_db?.[n];
    if (floor == null) return;
    series.push({ label: `noise floor ${channelLabel(n).split(' ')[0]}`, color: GAUGE_COLORS[i % GAUGE_COLORS.length], dash: [3, 4], width: 1 });
    data.push({ x: [f[0], f[f.length - 1]], y: [floor, floor] });
  });
  const plot = new XYPlot(parent, {
    title: 'Spectrum of the strain gauges', xLabel: 'frequency f (Hz)', yLabel: `strain amplitude (dB re 1)`,
    xLog: true, series, height: 280,
  });
  const modes = free.modes || [];
  plot.setData(data, {
    markers: modes.map((m) => ({ x: m.f_hz, label: `f${sub(m.index)} ${m.f_hz.toFixed(3)} Hz` })),
    caption: `resolution ${fmt(free.resolution_hz, 3)} Hz (1/T), bin ${fmt(free.bin_hz, 3)} Hz · ${free.window?.type ?? ''} window`,
  });
  plot.el.dataset.peaks = JSON.stringify(modes.map((m) => m.f_hz));
  return plot;
}

/**
 * One plot per mode: the band-passed gauge's half-cycle amplitudes (log scale) and the
 * straight line whose slope is the logarithmic decrement.
 * @param {HTMLElement} parent @param {any} free @returns {XYPlot[]}
 */
export function decayPlots(parent, free) {
  return (free.modes || []).filter((m) => m.decay?.t_s?.length).map((m) => {
    const p = new XYPlot(parent, {
      title: `Decay of mode ${m.index} (${channelLabel(m.decay.channel).split(' ')[0]}, band-passed)`,
      xLabel: 't (s)', yLabel: 'amplitude (µstrain)', yLog: true, height: 200,
      series: [{ label: 'half-cycle extrema', color: '#1f5fbf', kind: 'points', size: 5 },
        { label: 'fitted decay', color: '#b3141b' }],
    });
    const micro = (a) => a.map((v) => (v == null ? null : v * 1e6));
    p.setData([{ x: m.decay.t_s, y: micro(m.decay.amplitude) }, { x: m.decay.t_s, y: micro(m.decay.fit) }], {
      caption: m.zeta_log_decrement != null
        ? `δ = ${fmt(m.log_decrement, 4)} per cycle → ζ = ${pct(m.zeta_log_decrement)} ± ${pct(m.zeta_log_decrement_ci95)} (95 %)`
        : 'too few extrema above the noise for a decrement',
    });
    return p;
  });
}

/**
 * Measured mode shapes (curvature at the gauges relative to the reference gauge, ± sd) over
 * the model's curvature shape along the beam; the MAC in the caption.
 * @param {HTMLElement} parent @param {any} free @returns {XYPlot[]}
 */
export function shapePlots(parent, free) {
  return (free.shapes || []).map((s) => {
    const p = new XYPlot(parent, {
      title: `Mode shape ${s.mode} (${fmt(s.f_hz, 3)} Hz) — curvature at the gauges`,
      xLabel: 'position along the beam x (m)', yLabel: `curvature / gauge ${s.reference_gauge}'s (1)`, height: 220,
      series: [{ label: `model (mode ${s.model_mode ?? '–'})`, color: '#5c6b7a' },
        { label: 'model at the gauges', color: '#5c6b7a', kind: 'points', size: 7 },
        { label: 'measured ± sd', color: '#d9480f', kind: 'points', size: 7 }],
    });
    p.setData([
      s.curve ? { x: s.curve.x_m, y: s.curve.curvature } : null,
      s.model ? { x: s.gauges_m, y: s.model } : null,
      { x: s.gauges_m, y: s.measured, err: s.measured_sd },
    ], { caption: `MAC ${s.mac != null ? s.mac.toFixed(4) : '–'}` });
    return p;
  });
}

export function fmt(v, digits = 4) {
  if (v == null || !Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(Math.max(1, digits - 1));
  return Number(v.toPrecision(digits)).toString();
}

/** A damping ratio as a percentage: 0.0342 → "3.42 %". */
export function pct(v, digits = 3) {
  return v == null || !Number.isFinite(v) ? '–' : `${Number((100 * v).toPrecision(digits))} %`;
}
