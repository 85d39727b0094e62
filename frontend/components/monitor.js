// The live model monitor's banner on the live page: every second, is the nominal model
// still explaining the run (its filter's innovations look like sensor noise), or is it
// missing something? Then it says so plainly and offers to analyse the run so far:
// the session is being recorded, and the analysis reads what has been stored.

import { h, showError, clearError } from './feedback.js';
import { modelMonitor, startAnalysis } from '../api.js';

const EVERY_MS = 1000;
const TITLES = {
  'warming up': 'Model monitor: warming up.',
  watching: 'Model monitor: all well.',
  'missing-physics': '⚠ Model monitor:',
  ended: 'Model monitor: the run has ended.',
  off: 'Model monitor: off.',
};

export class MonitorBanner {
  /** @param {HTMLElement} parent @param {import('../app.js').AppContext} ctx */
  constructor(parent, ctx) {
    this.ctx = ctx;
    this.exp = null;
    this.timer = null;
    this.view = null;
    this.title = h('strong', { class: 'monitor-title' });
    this.message = h('span', { class: 'monitor-message' });
    this.counts = h('span', { class: 'monitor-counts muted' });
    this.btn = h('button', { type: 'button', id: 'monitor-analyse' }, 'Analyse the run so far');
    this.err = h('p', { id: 'monitor-error', class: 'error-text', role: 'alert' });
    this.el = h('section', { class: 'monitor', id: 'monitor', role: 'status', 'aria-live': 'polite', 'aria-label': 'model monitor', hidden: true },
      h('div', { class: 'monitor-text' }, this.title, ' ', this.message, ' ', this.counts),
      this.btn, this.err);
    parent.prepend(this.el);
    this.btn.addEventListener('click', () => this.analyse());
  }

  /** Watch an experiment (poll its monitor every second until it is over). @param {{id: string}} exp */
  watch(exp) {
    if (this.exp?.id === exp.id && this.timer) return;
    this.stop();
    this.exp = exp;
    this.el.hidden = false;
    clearError(this.err);
    this.show({ state: 'warming up', message: 'Waiting for the first window …' });
    this.poll();
    this.timer = setInterval(() => this.poll(), EVERY_MS);
  }

  /** Stop polling; the last message stays (e.g. "the run has ended"). */
  stop() {
    clearInterval(this.timer);
    this.timer = null;
  }

  hide() { this.stop(); this.exp = null; this.el.hidden = true; }

  async poll() {
    const exp = this.exp;
    if (!exp) return;
    try {
      const m = await modelMonitor(this.ctx.api, exp.id);
      if (this.exp !== exp) return;
      this.show(m);
      if (m.state === 'ended' || m.state === 'off') this.stop();
    } catch (e) {
      if (this.exp === exp) { showError(this.err, e); this.stop(); }
    }
  }

  /** @param {any} m the server's monitor view */
  show(m) {
    this.view = m;
    const state = m.state;
    this.el.dataset.state = state;
    this.title.textContent = TITLES[state] ?? `Model monitor: ${state}.`;
    this.message.textContent = m.message ?? '';
    this.counts.textContent = m.windows_checked
      ? `${m.windows_flagged} of ${m.windows_checked} windows of ${m.window_s} s exceeded the noise`
        + `${m.flag ? (m.flag.flagged ? ' (flagged: it clears after a sustained quiet)' : ' (the flag needs a sustained excess)') : ''}.` : '';
    const sid = m.session_id ?? this.exp?.session_id;
    this.btn.hidden = !sid || state === 'off';
    this.btn.className = state === 'missing-physics' ? 'primary' : '';
    this.btn.textContent = state === 'ended' ? 'Analyse this run' : 'Analyse the run so far';
  }

  async analyse() {
    const sid = this.view?.session_id ?? this.exp?.session_id;
    if (!sid) return;
    clearError(this.err);
    this.btn.disabled = true;
    try {
      const job = await startAnalysis(this.ctx.api, sid);
      this.ctx.router.go(`/analysis/${sid}?job=${job.id}`);
    } catch (e) {
      showError(this.err, e);
    } finally {
      this.btn.disabled = false;
    }
  }

  destroy() { this.stop(); this.el.remove(); }
}
