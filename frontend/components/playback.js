// A playhead over a recorded span: play/pause, speed and a timeline, for pages that show a
// session without streaming it (the analysis page drives the 3D view's follow and the
// plots' playhead from it). It keeps its own clock: nothing is sent until it moves.

import { h } from './feedback.js';

const TICK_MS = 100;
const SPEEDS = [0.1, 0.25, 0.5, 1, 2];

export class Playback {
  /**
   * @param {HTMLElement} parent
   * @param {(t: number, speed: number, paused: boolean, now: boolean) => void} onChange
   *        called on every tick while playing (now = false) and at once on play, pause and seek (now = true)
   */
  constructor(parent, onChange) {
    this.onChange = onChange;
    this.t0 = 0;
    this.t1 = 1;
    this.t = 0;
    this.speed = 0.5;
    this.paused = true;
    this.started = false;
    this.timer = null;
    const id = `pb-${Math.random().toString(36).slice(2, 7)}`;
    this.btn = h('button', { type: 'button', id: `${id}-play`, class: 'primary playback-play', 'aria-pressed': 'false' }, '▶ Play');
    this.speedSel = h('select', { id: `${id}-speed` }, ...SPEEDS.map((s) => h('option', { value: s, selected: s === this.speed }, `${s}×`)));
    this.slider = h('input', { id: `${id}-pos`, type: 'range', min: 0, max: 1, step: 0.001, value: 0, 'aria-describedby': `${id}-out` });
    this.out = h('output', { id: `${id}-out`, class: 'position', for: `${id}-pos` }, '0.00 s');
    this.el = h('div', { class: 'timeline playback' }, this.btn,
      h('label', { for: `${id}-speed` }, 'Speed'), this.speedSel,
      h('label', { for: `${id}-pos` }, 'Time'), this.slider, this.out);
    parent.append(this.el);
    this.btn.addEventListener('click', () => (this.paused ? this.play() : this.pause()));
    this.speedSel.addEventListener('change', () => { this.speed = Number(this.speedSel.value); this.emit(true); });
    this.slider.addEventListener('input', () => this.seek(Number(this.slider.value), false));
    this.slider.addEventListener('change', () => this.seek(Number(this.slider.value), true));
  }

  /** The span to play (s). */
  setRange(t0, t1) {
    this.started = true;
    this.t0 = t0;
    this.t1 = t1;
    this.slider.min = String(t0);
    this.slider.max = String(t1);
    this.seek(t0, true);
  }

  play() {
    if (this.t >= this.t1) this.t = this.t0;
    this.paused = false;
    this.last = performance.now();
    this.timer = setInterval(() => this.tick(), TICK_MS);
    this.render();
    this.emit(true);
  }

  pause() {
    this.paused = true;
    clearInterval(this.timer);
    this.render();
    this.emit(true);
  }

  seek(t, now) {
    this.t = Math.max(this.t0, Math.min(this.t1, t));
    this.render();
    this.emit(now);
  }

  tick() {
    const now = performance.now();
    this.t += ((now - this.last) / 1000) * this.speed;
    this.last = now;
    if (this.t >= this.t1) { this.t = this.t1; this.pause(); return; }
    this.render();
    this.emit(false);
  }

  render() {
    this.slider.value = String(this.t);
    this.out.textContent = `${this.t.toFixed(2)} s of ${this.t1.toFixed(2)} s`;
    this.btn.textContent = this.paused ? '▶ Play' : '❚❚ Pause';
    this.btn.setAttribute('aria-pressed', String(!this.paused));
  }

  emit(now) { this.onChange(this.t, this.speed, this.paused, now); }

  destroy() { clearInterval(this.timer); this.el.remove(); }
}
