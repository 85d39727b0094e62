// Replay page: a stored session streamed as live telemetry (same plots), a timeline to
// scrub, speed and pause, the 3D view following the replay with the model ghost,
// and downloads in every format.

import { h, showError, clearError } from '../components/feedback.js';
import { TelemetryCharts, plotChannels } from '../components/charts.js';
import { downloadButtons } from '../components/downloads.js';
import { View3D } from '../components/view3d.js';
import { lossLine } from '../components/integrity.js';

export const title = 'Replay';
const SPEEDS = [0.25, 0.5, 1, 2, 4, 8];

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx @param {string[]} params */
export function mount(root, ctx, params) {
  const page = new ReplayPage(root, ctx, params[0]);
  page.init();
  window.armlab.replay = page;
  return { unmount: () => { page.destroy(); if (window.armlab.replay === page) delete window.armlab.replay; } };
}

class ReplayPage {
  constructor(root, ctx, id) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.id = id;
    this.stream = null;
    this.charts = null;
    this.position = 0;
    this.speed = 1;
    this.paused = false;
    this.ended = false;
    this.scrubbing = false;

    this.meta = h('dl', { class: 'meta' });
    this.err = h('p', { id: 'replay-error', class: 'error-text', role: 'alert' });
    this.playBtn = h('button', { type: 'button', id: 'play', class: 'primary', 'aria-pressed': 'false' }, 'Pause');
    this.speedSel = h('select', { id: 'speed', name: 'speed' }, ...SPEEDS.map((s) => h('option', { value: s, selected: s === 1 }, `${s}×`)));
    this.slider = h('input', { id: 'timeline', type: 'range', min: 0, max: 1, step: 0.01, value: 0, 'aria-describedby': 'position' });
    this.pos = h('output', { id: 'position', class: 'position', for: 'timeline', 'aria-live': 'off' }, '0.00 s');
    this.state = h('p', { id: 'replay-state', role: 'status', 'aria-live': 'polite', class: 'muted' }, 'connecting …');
    this.lastEvent = h('p', { id: 'replay-event', class: 'muted', 'aria-live': 'polite' });
    this.dl = h('div');
    this.main = h('div');
    this.chartsBox = h('section', { class: 'panel charts-panel', 'aria-label': 'replayed plots' });
    root.append(
      h('section', { class: 'panel', 'aria-labelledby': 'replay-h' },
        h('h2', { id: 'replay-h' }, `Replay of session ${id.slice(0, 8)}`), this.meta,
        h('p', { class: 'row' }, h('a', { class: 'button', id: 'replay-analyse', href: `#/analysis/${id}` }, 'Analyse: where does the model fail?')),
        h('div', { class: 'timeline' },
          this.playBtn,
          h('label', { for: 'speed' }, 'Speed'), this.speedSel,
          h('label', { for: 'timeline' }, 'Position'), this.slider, this.pos),
        this.state, this.lastEvent, this.err,
        h('h3', {}, 'Download'), this.dl),
      this.main, this.chartsBox);
    this.view3d = new View3D(this.main, ctx, { caption: '3D view (translucent: the model)' });

    this.playBtn.addEventListener('click', () => this.togglePause());
    this.speedSel.addEventListener('change', () => this.setSpeed(Number(this.speedSel.value)));
    this.slider.addEventListener('input', () => { this.scrubbing = true; this.pos.textContent = this.fmtPos(Number(this.slider.value)); });
    this.slider.addEventListener('change', () => { this.scrubbing = false; this.seek(Number(this.slider.value)); });
  }

  async init() {
    try {
      this.info = await this.api.get(`/api/sessions/${this.id}`);
    } catch (e) { showError(this.err, e); this.state.textContent = 'Cannot replay this session.'; return; }
    const s = this.info;
    const items = [['rig', `${s.rig} (${s.rig_kind})`], ['kind', s.kind], ['controller', s.controller ?? '–'],
      ['started', s.started_at ? new Date(s.started_at).toLocaleString() : '–'], ['duration', `${(s.duration ?? 0).toFixed(2)} s`],
      ['samples', s.n_samples], ['end', s.end_reason ?? 'recording …'], ['events', (s.events || []).length]];
    this.meta.replaceChildren(...items.flatMap(([k, v]) => [h('dt', {}, k), h('dd', {}, String(v))]));
    this.meta.after(lossLine(s, 'replay-integrity'));
    this.dl.replaceChildren(downloadButtons(this.ctx, this.id));
    this.slider.min = String(s.t_first ?? 0);
    this.slider.max = String(s.t_last ?? 1);
    this.slider.value = this.slider.min;
    const units = {};
    this.charts = new TelemetryCharts(this.chartsBox, s.rig_kind, units);
    this.open();
  }

  open(from) {
    this.stream?.close();
    this.ended = false;
    const have = new Set(this.info.channels || []);
    // 't' explicitly: the live stream always adds it to a channel subset, the replay does not
    const channels = ['t', ...plotChannels(this.info.rig_kind)].filter((c) => have.has(c));
    this.charts.clear();
    this.stream = this.api.stream({ session: this.id, speed: this.speed, channels }, {
      hello: (m) => {
        this.state.textContent = `replaying at ${m.speed ?? this.speed}×`;
        this.setUnits(m.channels);
        if (from != null) this.seek(from);
      },
      telemetry: (m) => {
        this.charts.push(m.samples);
        this.showPosition(m.position, m.speed, m.paused);
        this.view3d.follow(this.id, m.position, m.speed, m.paused);
      },
      replay: (m) => {
        if (m.seek) this.charts.clear();
        this.showPosition(m.position, m.speed, m.paused);
        this.view3d.follow(this.id, m.position, m.speed, m.paused, true);
      },
      event: (m) => { this.lastEvent.textContent = `at t = ${m.t.toFixed(2)} s: ${m.kind} ${JSON.stringify(m.payload ?? {})}`; },
      end: () => {
        this.ended = true;
        this.state.textContent = 'Replay finished. Press Play to start again.';
        this.playBtn.textContent = 'Play';
        this.playBtn.setAttribute('aria-pressed', 'true');
        this.view3d.follow(this.id, this.position, this.speed, true, true);
      },
      error: (d) => showError(this.err, new Error(d)),
    });
  }

  setUnits(channels) {
    const units = Object.fromEntries((channels || []).map((c) => [c.name, c.unit]));
    if (!this._unitsSet && Object.keys(units).length) {
      this._unitsSet = true;
      this.charts.destroy();
      this.charts = new TelemetryCharts(this.chartsBox, this.info.rig_kind, units);
    }
  }

  fmtPos(p) {
    return `${p.toFixed(2)} s of ${(this.info?.t_last ?? 0).toFixed(2)} s`;
  }

  showPosition(position, speed, paused) {
    if (position == null) return;
    this.position = position;
    this.paused = !!paused;
    if (speed) this.speed = speed;
    if (!this.scrubbing) {
      this.slider.value = String(position);
      this.pos.textContent = this.fmtPos(position);
    }
    if (!this.ended) this.state.textContent = this.paused ? 'paused' : `replaying at ${this.speed}×`;
    this.playBtn.textContent = this.paused ? 'Play' : 'Pause';
    this.playBtn.setAttribute('aria-pressed', String(this.paused));
  }

  togglePause() {
    clearError(this.err);
    if (this.ended) { this.open(this.info.t_first); return; }
    this.stream?.send({ pause: !this.paused });
  }

  setSpeed(s) {
    this.speed = s;
    if (this.ended) return;
    this.stream?.send({ speed: s });
  }

  seek(t) {
    clearError(this.err);
    if (this.ended) { this.open(t); return; }
    this.charts.clear();
    this.stream?.send({ seek: t });
  }

  destroy() {
    this.stream?.close();
    this.charts?.destroy();
    this.view3d.destroy();
  }
}
