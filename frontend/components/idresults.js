// One identification result on the characterise page (POST /api/identify/sessions/{id};
// docs/identify.md, "JSON"): what was found and why, the method's plots and tables, and the
// comparison with the rig file's model.

import { h } from './feedback.js';
import { XYPlot } from './xyplot.js';
import { DAMPING_RELATION, term } from './glossary.js';
import { BodePlot } from './bode.js';
import { spectrumPlot, decayPlots, shapePlots, channelLabel, fmt, pct, sub } from './spectrum.js';

const METHOD = { free: 'Free vibration', sweep: 'Sweep / PRBS', ramp: 'Slow ramp' };

/** ± with the same precision: "9.4408 ± 0.0021" */
function pm(v, sd, digits = 5) {
  if (v == null) return '–';
  return sd != null && Number.isFinite(sd) && sd > 0 ? `${fmt(v, digits)} ± ${fmt(sd, 2)}` : fmt(v, digits);
}

/** A results table with its description above it (a caption would wrap at the table's width). */
function table(id, caption, head, rows) {
  return h('div', { class: 'table-box' },
    h('p', { class: 'muted table-note', id: `${id}-note` }, caption),
    h('table', { class: 'metrics', id, 'aria-describedby': `${id}-note` },
      h('thead', {}, h('tr', {}, ...head.map((s) => h('th', { scope: 'col' }, s)))),
      h('tbody', {}, ...rows.map((r) => h('tr', {}, ...r.map((c, i) => (i === 0 ? h('th', { scope: 'row' }, c) : h('td', {}, c))))))));
}

function dl(items) {
  return h('dl', { class: 'meta' }, ...items.filter(([, v]) => v != null && v !== '').flatMap(([k, v]) => [h('dt', {}, k), h('dd', {}, v)]));
}

export class IdResult {
  /** @param {HTMLElement} parent @param {any} res */
  constructor(parent, res) {
    this.res = res;
    this.plots = [];
    this.bode = null;
    this.el = h('div', { class: 'idresult', 'data-method': res.method });
    parent.append(this.el);
    const rec = res.record || {};
    this.el.append(
      h('h3', {}, `${METHOD[res.method] ?? res.method} of session ${String(res.session_id).slice(0, 8)} (rig ${res.rig})`),
      dl([['method', `${res.method}: ${res.method_reason}`],
        ['record', `${rec.samples ?? '–'} samples at ${fmt(rec.rate_hz, 4)} Hz, ${fmt(rec.duration_s, 4)} s`],
        ['rig version', `${res.session_rig_digest ?? res.rig_digest} (the version the session ran with)`]]));
    if (res.warnings?.length) {
      this.el.append(h('ul', { class: 'warning id-warnings', role: 'status' }, ...res.warnings.map((w) => h('li', {}, w))));
    }
    if (res.free) this.free(res.free);
    if (res.sweep) this.sweep(res.sweep);
    if (res.ramp) this.ramp(res.ramp);
    this.comparison(res.comparison || []);
  }

  free(fr) {
    const seg = fr.segment || {};
    this.el.append(dl([
      ['analysed', `${fmt(seg.t_start, 4)} – ${fmt(seg.t_end, 4)} s (${seg.samples} samples): ${seg.reason ?? ''}`],
      ['hub', `${fr.hub}: ${fr.hub_reason}`],
      ['model', fr.model ? `${fr.model.modes} modes, ${fr.model.boundary}, hub ${fr.model.hub}: ${fr.model.f_hz.map((f) => `${fmt(f, 4)} Hz`).join(', ')}` : null],
      ['window', fr.window?.note],
    ]));
    const spec = h('div', { class: 'plot-wide' });
    this.el.append(spec);
    this.plots.push(spectrumPlot(spec, fr));
    const modes = fr.modes || [];
    this.el.append(h('p', { class: 'help damping-relation' }, term('zeta', 'ζ'), ' ', DAMPING_RELATION, ' ', term('mac', 'MAC'), ': how alike the measured and the model\'s mode shapes are.'));
    this.el.append(table('modes-table', 'Identified modes: the fit over all gauges (headline), then the peak, half-power and logarithmic-decrement estimates',
      ['mode', 'f fit (Hz)', 'model f (Hz)', 'error', 'ζ fit', 'ζ half-power', 'ζ log decrement (95 %)', 'f peak (Hz)', 'SNR (dB)'],
      modes.map((m) => [`${m.index}${m.model_mode != null ? ` (model ${m.model_mode})` : ''}`,
        pm(m.f_hz, m.f_sd_hz, 6), fmt(m.model_f_hz, 5), m.error_percent != null ? `${fmt(m.error_percent, 3)} %` : '–',
        m.zeta != null ? `${pct(m.zeta)} ± ${pct(m.zeta_sd, 2)}` : '–', pct(m.zeta_half_power),
        m.zeta_log_decrement != null ? `${pct(m.zeta_log_decrement)} ± ${pct(m.zeta_log_decrement_ci95, 2)}` : '–',
        fmt(m.f_peak_hz, 5), fmt(m.snr_db, 3)])));
    const grid = h('div', { class: 'charts' });
    this.el.append(h('h4', {}, 'Decay lines and mode shapes against the model'), grid);
    this.plots.push(...decayPlots(grid, fr), ...shapePlots(grid, fr));
  }

  sweep(sw) {
    const fit = sw.fit || {};
    this.el.append(dl([
      ['analysed', `${fmt(sw.segment?.t_start, 4)} – ${fmt(sw.segment?.t_end, 4)} s (${sw.segment?.samples} samples)`],
      ['structure', fit.structure ? `${fit.structure}: ${fit.structure_rule}` : null],
      ['fit', fit.fit_percent != null ? `${fmt(fit.fit_percent, 3)} % (rms ${fmt(fit.rms_db, 3)} dB, ${fmt(fit.rms_deg, 3)}°) on ${fit.frequencies_used} lines; delay ${fmt(fit.delay_s * 1000, 3)} ms` : null],
      ['at bounds', fit.at_bounds?.length ? fit.at_bounds.join(', ') : null],
    ]));
    const box = h('div', { class: 'plot-wide' });
    this.el.append(box);
    this.bode = new BodePlot(box, sw.frf);
    const pz = [...(fit.poles || []).map((p) => ['pole', p]), ...(fit.zeros || []).map((z) => ['zero', z])];
    this.el.append(table('poles-table', 'Fitted poles and zeros (s-plane)', ['', 'label', 'f (Hz)', 'ζ', 'Re (1/s)', 'Im (rad/s)'],
      pz.map(([k, p]) => [k, p.label ?? '', fmt(p.f_hz, 5), fmt(p.zeta, 3), fmt(p.re, 4), fmt(p.im, 4)])));
    if (fit.arm) {
      const a = fit.arm;
      this.el.append(table('sweep-arm', `Arm structure: J_T = ${pm(a.J_T, a.J_T_sd, 4)} kg m² (model ${fmt(a.model_J_T, 4)})`,
        ['mode', 'f hub free (Hz)', 'ζ hub free', 'f hub locked (Hz)', 'ζ hub locked'],
        (a.modes || []).map((m, i) => [String(i + 1), pm(m.f_free_hz, m.f_free_sd_hz, 5), pct(m.zeta_free),
          pm(m.f_locked_hz, m.f_locked_sd_hz, 5), pct(m.zeta_locked)])));
    }
    if (fit.motor) {
      const m = fit.motor;
      this.el.append(dl([['real poles', (m.real_poles_per_s || []).map((p) => `${fmt(p, 4)} /s`).join(', ')],
        ['amplifier pole', m.amplifier_pole_per_s != null ? `${fmt(m.amplifier_pole_per_s, 4)} /s (τ = ${fmt(m.amplifier_time_constant_s * 1000, 3)} ms)` : null],
        ['motor poles', (m.motor_poles_per_s || []).map((p) => `${fmt(p, 4)} /s`).join(', ') + (m.nominal_motor_poles_per_s ? ` (datasheet ${(m.nominal_motor_poles_per_s).map((p) => fmt(p, 4)).join(', ')} /s)` : '')],
        ['shaft inertia', m.shaft_inertia != null ? `${fmt(m.shaft_inertia, 4)} kg m² (datasheet ${fmt(m.nominal_shaft_inertia, 4)})` : null],
        ['check', m.electrical_rate_check]]));
    }
  }

  ramp(rp) {
    const p = rp.parameters || {};
    const name = { J_T: 'J_T (total inertia)', coulomb: 'Coulomb friction', viscous: 'viscous friction', offset: 'torque offset' };
    this.el.append(table('ramp-table', `Least squares on J_T θ̈ = τ − T_c sgn θ̇ − b θ̇ − τ₀: ${rp.samples_used} of ${rp.samples} samples, kernel σ ${fmt(rp.kernel_sigma_s * 1000, 3)} ms, fit ${fmt(rp.fit_percent, 3)} %`,
      ['parameter', 'value ± 95 %', 'unit', 'model / datasheet'],
      Object.entries(p).map(([k, v]) => [name[k] ?? k, pm(v.value, v.ci95, 4), v.unit ?? '',
        v.model != null ? `${fmt(v.model, 4)} (${fmt(v.error_percent, 3)} %)` : v.datasheet_max != null ? `≤ ${fmt(v.datasheet_max, 3)} (datasheet max)` : '–'])));
    const fp = rp.friction_plot;
    if (fp) {
      const box = h('div', { class: 'plot-wide' });
      this.el.append(box);
      const plot = new XYPlot(box, { title: 'Friction against hub speed', xLabel: 'hub rate θ̇ (rad/s)',
        yLabel: 'τ − J_T θ̈ (N m)', height: 260,
        series: [{ label: 'fitted friction', color: '#b3141b', width: 1.5 }, { label: 'measured', color: '#1f5fbf', kind: 'points', size: 3 }] });
      plot.setData([{ x: fp.model_velocity, y: fp.model_torque }, { x: fp.velocity, y: fp.torque }]);
      this.plots.push(plot);
    }
  }

  comparison(rows) {
    if (!rows.length) return;
    this.el.append(table('comparison-table', "Measured beside the rig file's model",
      ['quantity', 'measured', 'model', 'error', 'from'],
      rows.map((r) => [r.quantity, `${pm(r.measured, r.sd, 5)} ${r.unit ?? ''}`, `${fmt(r.model, 5)} ${r.unit ?? ''}`,
        r.error_percent != null ? `${fmt(r.error_percent, 3)} %` : '–', r.source ?? ''])));
  }

  destroy() {
    this.plots.forEach((p) => p.destroy());
    this.bode?.destroy();
    this.el.remove();
  }
}

export { channelLabel, sub };
