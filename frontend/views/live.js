// Live page: choose rig, driver and controller; start/stop; setpoint with its limits;
// gains; loop health; the devices' own reports (CANopen EMCY, a drive's fault code) with
// the operator's fault reset; the 3D view and four live plots.

import { h, showError, clearError } from '../components/feedback.js';
import { TelemetryCharts, plotChannels } from '../components/charts.js';
import { GainsPanel } from '../components/gains.js';
import { View3D } from '../components/view3d.js';
import { MonitorBanner } from '../components/monitor.js';

export const title = 'Live';

const HEALTH_EVERY_MS = 1000;
const SETPOINT_FIELDS = {
  flexible_arm: { joints: [['theta', 'θ', 'rad']] },
  scara: { joints: [['theta1', 'θ₁', 'rad'], ['theta2', 'θ₂', 'rad'], ['d3', 'd₃', 'm']],
    tool: [['x', 'x', 'm'], ['y', 'y', 'm'], ['z', 'z', 'm']] },
};

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx */
export function mount(root, ctx) {
  const page = new LivePage(root, ctx);
  page.init();
  window.armlab.live = page;
  return { unmount: () => { page.destroy(); if (window.armlab.live === page) delete window.armlab.live; } };
}

class LivePage {
  constructor(root, ctx) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.exp = null;
    this.stream = null;
    this.charts = null;
    this.rigs = [];
    this.timers = [];
    this.spMode = 'joints';

    this.rigSel = h('select', { id: 'rig', name: 'rig' });
    this.driverSel = h('select', { id: 'driver', name: 'driver' });
    this.ctlSel = h('select', { id: 'controller', name: 'controller' });
    this.seed = h('input', { id: 'seed', name: 'seed', type: 'number', value: 1, step: 1, inputmode: 'numeric' });
    this.noise = h('input', { id: 'noise', name: 'noise', type: 'checkbox', checked: true });
    this.effects = h('input', { id: 'effects', name: 'effects', type: 'text', placeholder: 'e.g. hub_coulomb_friction:torque=0.05',
      'aria-describedby': 'effects-help' });
    this.startBtn = h('button', { type: 'submit', id: 'start', class: 'primary', 'data-operator': true }, 'Start');
    this.stopBtn = h('button', { type: 'button', id: 'stop', 'data-operator': true }, 'Stop');
    this.state = h('p', { id: 'exp-state', class: 'state', role: 'status', 'aria-live': 'polite' }, 'No experiment running.');
    this.expErr = h('p', { id: 'exp-error', class: 'error-text', role: 'alert' });
    // device events (EMCY, the fault code read after a stop), newest last, and the fault reset beside them
    this.deviceLog = h('ul', { id: 'device-events', class: 'device-events', 'aria-live': 'polite', 'aria-label': 'device events' });
    this.deviceSeen = new Set();
    this.faultBtn = h('button', { type: 'button', id: 'fault-reset', 'data-operator': true, hidden: true,
      title: 'Clear the drive fault (CiA 402 controlword bit 7) with no experiment running; the drive stays disabled until the next start' }, 'Fault reset');
    this.faultInfo = h('p', { id: 'fault-info', class: 'muted', role: 'status' });
    this.deviceBox = h('div', { class: 'device-box', hidden: true },
      h('h3', {}, 'Device events'), this.deviceLog, h('div', { class: 'row' }, this.faultBtn), this.faultInfo);
    this.simOpts = h('fieldset', { class: 'sim-opts' }, h('legend', {}, 'Simulator'),
      h('div', { class: 'row' }, h('label', { for: 'seed' }, 'Seed'), this.seed,
        this.noise, h('label', { for: 'noise' }, 'sensor noise')),
      h('label', { for: 'effects' }, 'Effects (comma-separated)'), this.effects,
      h('p', { id: 'effects-help', class: 'help' }, 'Physics the nominal model leaves out, added to the simulated rig.'));
    this.expForm = h('form', { class: 'exp-form', novalidate: true },
      h('div', { class: 'grid2' },
        h('label', { for: 'rig' }, 'Rig'), this.rigSel,
        h('label', { for: 'driver' }, 'Driver'), this.driverSel,
        h('label', { for: 'controller' }, 'Controller'), this.ctlSel),
      this.simOpts,
      h('div', { class: 'row' }, this.startBtn, this.stopBtn),
      this.state, this.expErr, this.deviceBox);

    this.spFields = h('div', { class: 'sp-fields' });
    this.spModeBox = h('div', { class: 'row sp-mode', role: 'radiogroup', 'aria-label': 'setpoint in' });
    this.duration = h('input', { id: 'sp-duration', name: 'duration', type: 'number', step: 'any', placeholder: 'quickest', 'data-operator': true,
      'aria-describedby': 'sp-duration-help' });
    this.spBtn = h('button', { type: 'submit', id: 'sp-apply', 'data-operator': true }, 'Move');
    this.spErr = h('p', { id: 'sp-error', class: 'error-text', role: 'alert' });
    this.spInfo = h('p', { id: 'sp-info', class: 'muted', 'aria-live': 'polite' });
    this.toolNow = h('p', { id: 'sp-tool-now', class: 'muted', hidden: true });
    this.joints = null;           // the SCARA's newest [θ₁, θ₂, d₃] (rad, rad, m) from the stream
    this.links = null;            // its link lengths a₁, a₂ (m), GET /api/view3d/geometry
    this.spForm = h('form', { class: 'sp-form', novalidate: true },
      this.spModeBox, this.spFields, this.toolNow,
      h('div', { class: 'grid3' },
        h('label', { for: 'sp-duration' }, 'Duration'), this.duration, h('span', { class: 'unit' }, 's')),
      h('p', { id: 'sp-duration-help', class: 'help' }, 'Empty: the quickest smooth move within the torque budget; 0: a step.'),
      h('div', { class: 'row' }, this.spBtn), this.spErr, this.spInfo);

    this.health = h('dl', { class: 'health', id: 'health' });
    this.healthWarn = h('p', { class: 'warning', role: 'status' });
    this.integrity = h('p', { id: 'live-integrity', class: 'muted integrity', 'aria-live': 'polite' });
    this.lost = { samples: 0, messages: 0 };

    const controls = h('aside', { class: 'controls', 'aria-label': 'experiment controls' },
      h('section', { class: 'panel', 'aria-labelledby': 'exp-h' }, h('h2', { id: 'exp-h' }, 'Experiment'), this.expForm),
      h('section', { class: 'panel', 'aria-labelledby': 'sp-h' }, h('h2', { id: 'sp-h' }, 'Setpoint'), this.spForm));
    controls.append(h('section', { class: 'panel', 'aria-labelledby': 'health-h' }, h('h2', { id: 'health-h' }, 'Loop health'),
      this.health, this.healthWarn, this.integrity));
    this.mainCol = h('div', { class: 'main-col' });
    this.chartsBox = h('section', { class: 'panel charts-panel', 'aria-label': 'live plots' });
    root.append(h('div', { class: 'live' }, controls, this.mainCol));
    this.view3d = new View3D(this.mainCol, ctx);
    this.monitor = new MonitorBanner(this.mainCol, ctx);   // the live model monitor, above the 3D view
    this.mainCol.append(this.chartsBox);
    this.gainsPanel = new GainsPanel(this.mainCol, ctx);

    this.rigSel.addEventListener('change', () => this.rigChanged());
    this.driverSel.addEventListener('change', () => { this.simOpts.hidden = this.driverSel.value !== 'sim'; });
    this.expForm.addEventListener('submit', (e) => { e.preventDefault(); this.start(); });
    this.faultBtn.addEventListener('click', () => this.faultReset());
    this.stopBtn.addEventListener('click', () => this.stop());
    this.spForm.addEventListener('submit', (e) => { e.preventDefault(); this.setpoint(); });
    this._onEstop = () => this.refreshExperiment();
    document.addEventListener('armlab:estop', this._onEstop);
  }

  async init() {
    try {
      const [rigs, drivers, exps] = await Promise.all([this.ctx.rigs(), this.api.get('/api/drivers'),
        this.api.get('/api/experiments')]);
      this.rigs = rigs;
      this.rigSel.replaceChildren(...rigs.map((r) => h('option', { value: r.name },
        `${r.name} (${r.kind === 'scara' ? 'SCARA' : 'flexible arm'})`)));
      this.driverSel.replaceChildren(...drivers.map((d) => h('option', { value: d.name, title: d.summary }, d.name)));
      this.driverSel.value = drivers.some((d) => d.name === 'sim') ? 'sim' : drivers[0]?.name;
      const running = exps.find((e) => e.state === 'running' || e.state === 'starting');
      const arm = rigs.find((r) => r.kind === 'flexible_arm');
      if (running) this.rigSel.value = running.rig;
      else if (arm) this.rigSel.value = arm.name;
      this.rigChanged(exps);
    } catch (e) { showError(this.expErr, e); }
  }

  get rig() { return this.rigs.find((r) => r.name === this.rigSel.value); }

  /** A new rig chosen: its controllers, setpoint fields and limits, plots; attach to its running experiment. */
  async rigChanged(exps) {
    const rig = this.rig;
    if (!rig) return;
    const prev = this.ctlSel.value;
    this.ctlSel.replaceChildren(...rig.controllers.map((c) => h('option', { value: c }, c)));
    if (rig.controllers.includes(prev)) this.ctlSel.value = prev;
    else if (rig.controllers.includes('lqr')) this.ctlSel.value = 'lqr';
    this.renderSetpointFields();
    if (!this.charts || this.charts.kind !== rig.kind) this.makeCharts(rig.kind, rig);
    try {
      exps = exps || await this.api.get('/api/experiments');
      const mine = exps.find((e) => e.rig === rig.name && (e.state === 'running' || e.state === 'starting'));
      if (mine) this.attach(mine);
      else if (!this.exp || this.exp.rig !== rig.name) this.detach('No experiment running on this rig.');
    } catch (e) { showError(this.expErr, e); }
  }

  makeCharts(kind, rig) {
    this.charts?.destroy();
    const units = Object.fromEntries((rig?.channels || []).map((c) => [c.name, c.unit]));
    this.charts = new TelemetryCharts(this.chartsBox, kind, units);
  }

  renderSetpointFields() {
    const rig = this.rig;
    const spec = SETPOINT_FIELDS[rig.kind];
    const modes = Object.keys(spec);
    if (!modes.includes(this.spMode)) this.spMode = modes[0];
    this.spModeBox.replaceChildren();
    if (modes.length > 1) {
      for (const m of modes) {
        const id = `sp-mode-${m}`;
        const r = h('input', { type: 'radio', name: 'sp-mode', id, value: m, checked: m === this.spMode });
        r.addEventListener('change', () => { this.spMode = m; this.renderSetpointFields(); });
        this.spModeBox.append(r, h('label', { for: id }, m === 'joints' ? 'joints' : 'tool position (straight line)'));
      }
    }
    const lim = rig.setpoint_limits || {};
    this.spFields.replaceChildren(h('div', { class: 'grid3' }, ...spec[this.spMode].flatMap(([name, sym, unit]) => {
      const id = `sp-${name}`;
      const l = lim[name];
      const limits = l ? `limits ${l[0].toFixed(3)} … ${l[1].toFixed(3)} ${unit}` : 'within reach';
      return [h('label', { for: id }, sym),
        h('input', { id, name, type: 'number', step: 'any', required: true, 'data-operator': true, 'aria-describedby': `${id}-lim sp-error` }),
        h('span', { class: 'unit', id: `${id}-lim` }, `${unit} · ${limits}`)];
    })));
    this.toolNow.hidden = !(rig.kind === 'scara' && this.spMode === 'tool');
    if (rig.kind === 'scara') this.loadLinks(rig.name);
    this.showTool(true);
    const durLim = lim.duration;
    this.duration.title = durLim ? `${durLim[0]} … ${durLim[1]} s` : '';
  }

  async loadLinks(name) {
    if (this.links?.rig === name) return;
    try {
      const g = await this.api.get(`/api/view3d/geometry?rig=${encodeURIComponent(name)}`);
      this.links = { rig: name, a: g.link_lengths };
      this.showTool(true);
    } catch { this.links = null; }
  }

  /**
   * The tool position now, p = [a₁c₁ + a₂c₁₂, a₁s₁ + a₂s₁₂, d₃] (physics-notes §5, (5.1)), written
   * under the x, y, z fields; with `fill`, empty fields get it (a straight line starts from there).
   */
  showTool(fill = false) {
    if (this.toolNow.hidden) return;
    const q = this.joints;
    const a = this.links?.a;
    if (!q || !a) { this.toolNow.textContent = 'tool now: – (no experiment streaming)'; return; }
    const p = [a[0] * Math.cos(q[0]) + a[1] * Math.cos(q[0] + q[1]), a[0] * Math.sin(q[0]) + a[1] * Math.sin(q[0] + q[1]), q[2]];
    this.toolNow.dataset.xyz = JSON.stringify(p);
    this.toolNow.textContent = `tool now: x = ${p[0].toFixed(4)} m, y = ${p[1].toFixed(4)} m, z = ${p[2].toFixed(4)} m`;
    if (fill) {
      ['x', 'y', 'z'].forEach((k, i) => {
        const f = this.spForm.querySelector(`[name="${k}"]`);
        if (f && f.value === '') f.value = p[i].toFixed(4);
      });
    }
  }

  setRunningUi(running) {
    this.startBtn.disabled = running;
    this.stopBtn.disabled = !running;
    this.spBtn.disabled = !running;
    this.rigSel.disabled = false;
  }

  async start() {
    clearError(this.expErr, this.expForm);
    const body = { rig: this.rigSel.value, driver: this.driverSel.value, controller: this.ctlSel.value };
    if (body.driver === 'sim') {
      const opts = { noise: this.noise.checked };
      if (this.seed.value !== '') opts.seed = Number(this.seed.value);
      const fx = this.effects.value.split(',').map((s) => s.trim()).filter(Boolean);
      if (fx.length) opts.effects = fx;
      body.driver_options = opts;
    }
    this.startBtn.disabled = true;
    const t0 = performance.now();
    const say = () => {
      const sec = (performance.now() - t0) / 1000;
      // the server answers once the loop runs; it does not report its steps yet, so say what a start involves
      const step = sec < 3 ? 'the server opens the driver and starts the loop process'
        : 'not answered yet: a first start on a rig builds and compiles its model and controller (tens of seconds on a busy machine); later starts are quick';
      this.state.textContent = `Starting ${body.controller} on ${body.rig} (${body.driver}) … ${sec.toFixed(0)} s: ${step}.`;
      this.state.dataset.startS = sec.toFixed(1);
    };
    say();
    const ticker = setInterval(say, 500);
    try {
      const exp = await this.api.post('/api/experiments', body);
      clearInterval(ticker);
      this.attach(exp);
      this.ctx.refreshStatus();
    } catch (e) {
      clearInterval(ticker);
      showError(this.expErr, e, this.expForm);
      this.state.textContent = 'Not started.';
      this.startBtn.disabled = false;
      if (/fault-reset/.test(e.message ?? '')) this.offerFaultReset({ rig: body.rig, driver: body.driver, driver_options: body.driver_options ?? {} });
    }
  }

  /** One device event (from the stream or the experiment's events), shown once. */
  addDeviceEvent(ev) {
    if (ev.kind !== 'emcy' && ev.kind !== 'fault') return;
    const p = ev.payload ?? {};
    const key = `${ev.kind}|${ev.t}|${p.node}|${p.code}`;
    if (this.deviceSeen.has(key)) return;
    this.deviceSeen.add(key);
    const at = ev.t == null ? '' : `t = ${Number(ev.t).toFixed(3)} s: `;
    const text = p.text ?? `${p.node}: ${p.code_hex} ${p.words}`;
    this.deviceLog.append(h('li', { class: p.reset ? 'muted' : 'error-text', 'data-kind': ev.kind, 'data-code': p.code_hex ?? '' }, at + text));
    this.deviceBox.hidden = false;
    if (!p.reset) this.offerFaultReset(this.exp);
  }

  /** Show the fault reset for the rig and driver options of `target` (an experiment or a refused start). */
  offerFaultReset(target) {
    if (!target || target.driver !== 'canopen') return;
    this.faultTarget = { rig: target.rig, driver_options: target.driver_options ?? {} };
    this.deviceBox.hidden = false;
    this.faultBtn.hidden = false;
  }

  async faultReset() {
    if (!this.faultTarget) return;
    if (this.exp && (this.exp.state === 'running' || this.exp.state === 'starting')) {
      this.faultInfo.textContent = 'Stop the experiment first: a fault reset needs the bus to itself.';
      return;
    }
    this.faultBtn.disabled = true;
    this.faultInfo.textContent = 'Resetting the drive fault …';
    try {
      const r = await this.api.post('/api/drivers/canopen/fault-reset', this.faultTarget);
      this.faultInfo.textContent = r.amplifiers.map((a) => (a.was === a.now
        ? `${a.node}: ${a.now} (no fault)`
        : `${a.node}: was ${a.was} (${a.fault_hex} ${a.fault}), now ${a.now}`)).join('; ') + '. Start again when ready.';
      this.faultBtn.hidden = true;
      clearError(this.expErr);
    } catch (e) {
      this.faultInfo.textContent = '';
      showError(this.expErr, e);
    } finally {
      this.faultBtn.disabled = false;
    }
  }

  async stop() {
    if (!this.exp) return;
    clearError(this.expErr);
    this.stopBtn.disabled = true;
    try {
      this.showExperiment(await this.api.post(`/api/experiments/${this.exp.id}/stop`));
    } catch (e) { showError(this.expErr, e); this.stopBtn.disabled = false; }
    this.ctx.refreshStatus();
  }

  /** Follow a running experiment: stream, plots, gains, loop health. */
  attach(exp) {
    if (this.exp?.id === exp.id && this.stream && !this.stream.closed) { this.showExperiment(exp); return; }
    this.detach();
    this.exp = exp;
    this.deviceLog.replaceChildren();
    this.deviceSeen.clear();
    this.deviceBox.hidden = true;
    this.faultBtn.hidden = true;
    this.faultInfo.textContent = '';
    const rig = this.rigs.find((r) => r.name === exp.rig);
    if (this.rigSel.value !== exp.rig) { this.rigSel.value = exp.rig; this.renderSetpointFields(); }
    this.makeCharts(exp.kind, rig);
    this.showExperiment(exp);
    this.stream = this.api.stream({ experiment: exp.id, channels: plotChannels(exp.kind) }, {
      telemetry: (m) => {
        this.charts.push(m.samples);
        if (m.dropped_samples || this.stream?.lostMessages !== this.lost.messages) this.showLoss(m.dropped_samples ?? 0);
        const c = m.samples;
        if (exp.kind === 'scara' && c.theta1?.length) {
          const i = c.theta1.length - 1;
          const first = !this.joints;
          this.joints = [c.theta1[i], c.theta2[i], c.d3[i]];
          const now = performance.now();
          if (first || now - (this._toolShown ?? 0) > 250) { this._toolShown = now; this.showTool(first); }
        }
      },
      event: (m) => {
        if (m.kind === 'setpoint') this.spInfo.textContent = `setpoint in force: ${describeSetpoint(m.payload)}`;
        this.addDeviceEvent(m);
      },
      end: (m) => { this.exp = { ...this.exp, state: 'stopped', end_reason: m.reason, end_detail: m.detail }; this.showExperiment(this.exp); this.refreshExperiment(); },
      error: (d) => showError(this.expErr, new Error(d)),
    });
    this.lost = { samples: 0, messages: 0 };
    this.showLoss(0);
    this.gainsPanel.load(exp);
    this.monitor.watch(exp);
    this.timers.push(setInterval(() => this.refreshExperiment(), HEALTH_EVERY_MS));
  }

  /** Samples lost, as they happen: by the server before streaming (ring overrun), messages this page missed. */
  showLoss(dropped) {
    this.lost.samples += dropped;
    this.lost.messages = this.stream?.lostMessages ?? 0;
    const { samples, messages } = this.lost;
    this.integrity.dataset.samples = String(samples);
    this.integrity.dataset.messages = String(messages);
    this.integrity.className = samples || messages ? 'warning integrity' : 'muted integrity';
    this.integrity.textContent = samples || messages
      ? `Data lost on the way here: ${samples} sample${samples === 1 ? '' : 's'} dropped by the server before streaming`
        + `${messages ? `, ${messages} message${messages === 1 ? '' : 's'} this page did not keep up with` : ''}; the plots show a gap there.`
        + ' What the recording lost is listed with the session.'
      : 'No samples lost so far.';
  }

  detach(message) {
    this.stream?.close();
    this.stream = null;
    this.timers.forEach(clearInterval);
    this.timers = [];
    if (message) {
      this.exp = null;
      this.monitor.hide();
      this.state.textContent = message;
      this.gainsPanel.load(null);
      this.health.replaceChildren();
      this.setRunningUi(false);
    }
  }

  async refreshExperiment() {
    if (!this.exp) return;
    try {
      const e = await this.api.get(`/api/experiments/${this.exp.id}`);
      this.showExperiment(e);
      this.showHealth(e.loop);
      if (e.state !== 'running' && e.state !== 'starting') {
        this.timers.forEach(clearInterval);
        this.timers = [];
        this.gainsPanel.setEnabled(false);
      }
    } catch (err) { showError(this.expErr, err); }
  }

  showExperiment(e) {
    this.exp = { ...this.exp, ...e };
    const running = e.state === 'running' || e.state === 'starting';
    this.setRunningUi(running);
    this.state.dataset.state = e.state;
    this.state.dataset.reason = e.end_reason ?? '';
    this.state.textContent = running
      ? `Running: ${e.controller} on ${e.rig} (${e.driver}), experiment ${e.id}${e.session_id ? `, recorded as session ${e.session_id.slice(0, 8)}` : ''}.`
      : `Stopped (${e.end_reason ?? e.state})${e.end_detail ? `: ${e.end_detail}` : ''}. Experiment ${e.id}${e.session_id ? `, session ${e.session_id.slice(0, 8)}` : ''}.`;
    if (e.setpoint) this.spInfo.textContent = `setpoint in force: ${describeSetpoint(e.setpoint)}`;
    (e.events ?? []).forEach((ev) => this.addDeviceEvent(ev));
    if (!running && /0x603F/.test(e.end_detail ?? '')) this.offerFaultReset(this.exp);
  }

  showHealth(loop) {
    if (!loop) return;
    const f = (v, d = 1) => (v == null ? '–' : Number(v).toFixed(d));
    const items = [
      ['rate', `${f(loop.rate_hz, 2)} Hz (nominal ${f(loop.nominal_rate_hz, 0)})`],
      ['period error p99', `${f(loop.period_error_p99_us)} µs`],
      ['lateness p99', `${f(loop.lateness_p99_us)} µs`],
      ['overruns', loop.overruns ?? '–'],
      ['cycles', loop.cycles ?? '–'],
      ['stale cycles', loop.stale_cycles ?? '–'],
      ['scheduler', loop.scheduler ?? '–'],
    ];
    this.health.replaceChildren(...items.flatMap(([k, v]) => [h('dt', {}, k), h('dd', { 'data-key': k }, String(v))]));
    this.healthWarn.textContent = loop.warning ?? '';
  }

  async setpoint() {
    clearError(this.spErr, this.spForm);
    if (!this.exp) return;
    const body = {};
    for (const [name] of SETPOINT_FIELDS[this.rig.kind][this.spMode]) {
      const v = this.spForm.querySelector(`[name="${name}"]`).value;
      if (v === '') { showError(this.spErr, new Error(`${name}: enter a value`)); return; }
      body[name] = Number(v);
    }
    if (this.duration.value !== '') body.duration = Number(this.duration.value);
    this.spBtn.disabled = true;
    try {
      const r = await this.api.put(`/api/experiments/${this.exp.id}/setpoint`, body);
      this.spInfo.textContent = `moving: ${describeSetpoint(r.setpoint)}`;
    } catch (e) {
      showError(this.spErr, e, this.spForm);
    } finally {
      this.spBtn.disabled = !(this.exp && this.exp.state === 'running');
    }
  }

  destroy() {
    this.detach();
    document.removeEventListener('armlab:estop', this._onEstop);
    this.charts?.destroy();
    this.view3d.destroy();
    this.monitor.destroy();
  }
}

function describeSetpoint(sp) {
  if (!sp) return '–';
  const parts = [];
  for (const [k, u] of [['theta', 'rad'], ['theta1', 'rad'], ['theta2', 'rad'], ['d3', 'm'], ['x', 'm'], ['y', 'm'], ['z', 'm']]) {
    if (sp[k] != null) parts.push(`${k} = ${Number(sp[k]).toFixed(3)} ${u}`);
  }
  if (sp.duration != null) parts.push(sp.duration === 0 ? 'step' : `over ${Number(sp.duration).toFixed(2)} s${sp.stretched ? ' (stretched)' : ''}`);
  return parts.join(', ');
}
