// The Bode plot of a sweep with its coherence: measured H₁ (Welch), the nominal model's
// response and the fitted transfer function, for the channel the user picks (torque → θ̇,
// → the encoder's differenced angle, → each strain); docs/identify.md, "sweep".

import { h } from './feedback.js';
import { XYPlot } from './xyplot.js';
import { channelLabel, fmt } from './spectrum.js';

const C = { meas: '#1f5fbf', model: '#5c6b7a', fit: '#d9480f', coh: '#1a7a34' };

export class BodePlot {
  /** @param {HTMLElement} parent @param {any} frf the sweep's `frf` */
  constructor(parent, frf) {
    this.frf = frf;
    const names = Object.keys(frf.channels);
    this.select = h('select', { id: 'bode-channel', name: 'channel' },
      ...names.map((n) => h('option', { value: n }, `torque → ${channelLabel(n)}`)));
    this.el = h('div', { class: 'bode' },
      h('div', { class: 'row' }, h('label', { for: 'bode-channel' }, 'Response'), this.select,
        h('span', { class: 'muted' }, `Welch H₁: ${frf.averages} averages of ${frf.segment_samples} samples, resolution ${fmt(frf.resolution_hz, 3)} Hz`)));
    parent.append(this.el);
    this.plots = [];
    this.select.addEventListener('change', () => this.show(this.select.value));
    this.show(names.includes('theta_dot') ? 'theta_dot' : names[0]);
  }

  /** @param {string} name a channel of frf.channels */
  show(name) {
    this.select.value = name;
    this.plots.forEach((p) => p.destroy());
    const ch = this.frf.channels[name];
    const f = this.frf.f_hz;
    const unit = ch.unit || '';
    const hasFit = Array.isArray(ch.fit_magnitude_db);
    const series = (what) => [{ label: `measured ${what}`, color: C.meas },
      { label: 'model (rig file)', color: C.model, dash: [6, 4] },
      ...(hasFit ? [{ label: 'fitted', color: C.fit }] : [])];
    const mag = new XYPlot(this.el, { title: `Magnitude, torque → ${channelLabel(name)}`, xLabel: 'frequency f (Hz)',
      yLabel: `|H| (dB re 1 ${unit})`, xLog: true, height: 230, series: series('|H₁|') });
    mag.setData([{ x: f, y: ch.magnitude_db }, { x: f, y: ch.model_magnitude_db },
      ...(hasFit ? [{ x: f, y: ch.fit_magnitude_db }] : [])]);
    const ph = new XYPlot(this.el, { title: 'Phase', xLabel: 'frequency f (Hz)', yLabel: 'phase (°)', xLog: true,
      height: 200, yRange: [-185, 185], yTicks: [-180, -90, 0, 90, 180], series: series('∠H₁') });
    ph.setData([{ x: f, y: unwrapGaps(ch.phase_deg) }, { x: f, y: unwrapGaps(ch.model_phase_deg) },
      ...(hasFit ? [{ x: f, y: unwrapGaps(ch.fit_phase_deg) }] : [])]);
    const coh = new XYPlot(this.el, { title: 'Coherence', xLabel: 'frequency f (Hz)', yLabel: 'γ² (1)', xLog: true,
      height: 160, yRange: [0, 1.02], series: [{ label: 'γ²', color: C.coh }] });
    coh.setData([{ x: f, y: ch.coherence }]);
    this.plots = [mag, ph, coh];
    this.el.dataset.channel = name;
  }

  destroy() {
    this.plots.forEach((p) => p.destroy());
    this.el.remove();
  }
}

/**
 * The phase is wrapped to (−180°, 180°]: no line is drawn across a wrap (a gap instead of a
 * vertical stroke through the plot).
 * @param {(number|null)[]} p @returns {(number|null)[]}
 */
function unwrapGaps(p) {
  if (!p) return [];
  const out = Array.from(p);
  for (let i = 1; i < out.length; i++) {
    if (p[i] != null && p[i - 1] != null && Math.abs(p[i] - p[i - 1]) > 180) out[i - 1] = null;
  }
  return out;
}
