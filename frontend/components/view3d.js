// The 3D view: viser's client in a frame (served by the lab server at /viser/, its
// WebSocket relayed with our token), the beam-deflection exaggeration slider, and —
// on the replay page — "follow": the server draws the replayed session at the
// replay's position, with the translucent model ghost. The controls travel over
// /ws/view3d; the server lets go of a follow when this page's socket closes.

import { h, showError, clearError } from './feedback.js';

const FOLLOW_RENEW_MS = 1000;
const FOLLOW_MIN_MS = 50;     // at most 20 immediate follows a second (a held arrow key)

export class View3D {
  /**
   * @param {HTMLElement} parent
   * @param {import('../app.js').AppContext} ctx
   * @param {{caption?: string}} [opts]
   */
  constructor(parent, ctx, opts = {}) {
    this.ctx = ctx;
    this.state = null;
    this._lastFollow = 0;
    this._pending = null;
    const sliderId = `exag-${Math.random().toString(36).slice(2, 8)}`;
    this.slider = h('input', { id: sliderId, type: 'range', min: 1, max: 50, step: 1, value: 10,
      'aria-describedby': `${sliderId}-v` });
    this.value = h('output', { id: `${sliderId}-v`, for: sliderId }, '× 10');
    this.err = h('p', { class: 'error-text', role: 'alert' });
    this.sources = h('p', { class: 'view3d-sources', 'aria-live': 'polite' }, 'connecting to the 3D view …');
    const detailId = `${sliderId}-detail`;
    this.detail = h('select', { id: detailId },
      h('option', { value: '1' }, 'full'), h('option', { value: '0.5' }, 'half'));
    const software = softwareWebGL();
    this.detail.value = localStorage.getItem('armlab_3d_detail') ?? (software ? '0.5' : '1');
    const fpsId = `${sliderId}-fps`;
    this.fps = h('select', { id: fpsId },
      h('option', { value: '0' }, 'display'), h('option', { value: '30' }, '30/s'), h('option', { value: '15' }, '15/s'), h('option', { value: '10' }, '10/s'));
    // software WebGL: each 3D frame is read back on this page's main thread; fewer frames keep it free
    this.fps.value = localStorage.getItem('armlab_3d_fps') ?? (software ? '10' : '0');
    this.frame = h('iframe', { src: this.frameUrl(), title: '3D view: flexible arm (left) and SCARA (right)', class: 'view3d-frame' });
    this.el = h('section', { class: 'panel view3d', 'aria-label': '3D view' },
      h('div', { class: 'view3d-head' },
        h('h2', {}, opts.caption ?? '3D view'),
        h('label', { for: sliderId }, 'Beam deflection drawn'), this.slider, this.value,
        h('label', { for: detailId, title: 'rendering resolution: half costs a quarter of the pixels' }, 'Detail'), this.detail,
        h('label', { for: fpsId, title: 'frames drawn per second; without a GPU every frame costs this page\'s main thread' }, 'Frames'), this.fps),
      this.frame, this.sources, this.err);
    for (const [sel, key] of [[this.detail, 'armlab_3d_detail'], [this.fps, 'armlab_3d_fps']]) {
      sel.addEventListener('change', () => {
        localStorage.setItem(key, sel.value);
        this.frame.src = this.frameUrl();
      });
    }
    parent.append(this.el);
    this.frame.addEventListener('load', () => {
      try { ctx.armEstopKey(this.frame.contentWindow); } catch { /* not same-origin: the button still works */ }
      try { dismissOnce(this.frame.contentDocument); } catch { /* not same-origin */ }
    });
    this.slider.addEventListener('input', () => { this.value.textContent = `× ${this.slider.value}`; });
    this.slider.addEventListener('change', () => this.send({ exaggeration: Number(this.slider.value) }));
    this.connect();
  }

  /** viser's page; `fixedDpr` below 1 renders fewer pixels, `maxFps` fewer frames (software WebGL reads every frame back). */
  frameUrl() {
    const q = new URLSearchParams();
    if (this.detail.value !== '1') q.set('fixedDpr', this.detail.value);
    if (this.fps.value !== '0') q.set('maxFps', this.fps.value);
    const s = q.toString();
    return s ? `/viser/?${s}` : '/viser/';
  }

  connect() {
    this.ws = new WebSocket(this.ctx.api.socketUrl('/ws/view3d'));   // the token rides in the same-site cookie
    this.ws.onopen = () => { if (this._pending) { this.ws.send(JSON.stringify(this._pending)); this._pending = null; } };
    this.ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === 'error') { showError(this.err, new Error(m.msg)); return; }
      if (m.type === 'state') this.show(m);
    };
    this.ws.onclose = (ev) => {
      if (this.closed) return;
      this.sources.textContent = ev.code === 1008 ? '3D view: the server refused the token'
        : '3D view disconnected; retrying …';
      setTimeout(() => { if (!this.closed) this.connect(); }, 2000);
    };
  }

  show(m) {
    this.state = m;
    clearError(this.err);
    if (document.activeElement !== this.slider) {
      this.slider.value = String(Math.min(50, m.exaggeration));
      this.value.textContent = `× ${m.exaggeration}`;
    }
    const parts = Object.entries(m.sources).map(([k, v]) => `${k === 'scara' ? 'SCARA' : 'arm'}: ${v}`);
    this.sources.textContent = parts.length ? parts.join(' · ') : 'no experiment yet: the rigs are drawn at rest';
  }

  send(obj) {
    if (this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(obj));
    else this._pending = obj;
  }

  /**
   * Ask the server to draw `session` at `position` (s); at most once a second unless `now`.
   * @param {string} session @param {number} position @param {number} speed @param {boolean} paused @param {boolean} [now]
   */
  follow(session, position, speed, paused, now = false) {
    const t = performance.now();
    this._want = { session, position, speed, paused };
    clearTimeout(this._trail);
    if (now && t - this._lastFollow < FOLLOW_MIN_MS) {
      // many changes at once (arrow keys held, a busy page): send the last one shortly, never drop it
      this._trail = setTimeout(() => this._sendFollow(), FOLLOW_MIN_MS);
      return;
    }
    if (!now && t - this._lastFollow < FOLLOW_RENEW_MS) {
      // between renewals the server moves on at `speed`; the newest state still goes out in the end
      this._trail = setTimeout(() => this._sendFollow(), FOLLOW_RENEW_MS - (t - this._lastFollow));
      return;
    }
    this._sendFollow();
  }

  _sendFollow() {
    if (!this._want || this.closed) return;
    this._lastFollow = performance.now();
    this.followSent = { ...this._want };
    this.send({ follow: this._want });
  }

  destroy() {
    this.closed = true;
    clearTimeout(this._trail);
    this.ws.close();
    this.el.remove();
  }
}

const NOTICE_KEY = 'armlab_webgl_notice_seen';
const NOTICE_CLOSE = '.mantine-Notification-closeButton, .mantine-Notification-root button, [class*=Notification] button[aria-label]';

/**
 * viser's notice about software WebGL covers the scene on every page load. Shown once per browser:
 * the first time it stays until the user closes it (remembered in localStorage); after that it is
 * closed as soon as it appears. The frame is same-origin (served by the lab server at /viser/).
 * @param {Document} doc the 3D frame's document
 */
function dismissOnce(doc) {
  if (!doc?.body) return;
  const seen = () => localStorage.getItem(NOTICE_KEY) === '1';
  const look = () => {
    for (const btn of doc.querySelectorAll(NOTICE_CLOSE)) {
      const box = btn.closest('.mantine-Notification-root, [class*=Notification-root]') ?? btn.parentElement;
      if (!/webgl|software|gpu|hardware acceleration/i.test(box?.textContent ?? '')) continue;
      if (seen()) { btn.click(); if (box) box.style.display = 'none'; }
      else if (!btn.dataset.armlab) {
        btn.dataset.armlab = '1';
        btn.addEventListener('click', () => localStorage.setItem(NOTICE_KEY, '1'));
      }
    }
  };
  look();
  const mo = new MutationObserver(look);
  mo.observe(doc.body, { childList: true, subtree: true });
  setTimeout(() => mo.disconnect(), 30000);        // the notice comes at start-up; stop watching after
}

/** True when WebGL runs in software (SwiftShader, llvmpipe): every 3D frame then costs the main thread. */
function softwareWebGL() {
  try {
    const gl = document.createElement('canvas').getContext('webgl');
    if (!gl) return true;
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    const name = ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
    gl.getExtension('WEBGL_lose_context')?.loseContext();
    return /swiftshader|llvmpipe|software/i.test(String(name));
  } catch { return true; }
}
