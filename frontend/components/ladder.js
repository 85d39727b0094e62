// The error ladder: the model's fit after each added effect, nominal first, as a column
// of bars, so the user watches the error fall step by step. Plain HTML (an ordered list),
// readable by a screen reader and by the tests.

import { h } from './feedback.js';
import { effectName, pct } from './physics.js';

/**
 * @typedef {object} Rung
 * @property {string} step          "nominal" or an effect id
 * @property {number|null} fit_percent  mean fit % over the channels (null: still computing)
 * @property {number} [cost]        the normalised prediction error
 */

export class Ladder {
  /** @param {HTMLElement} parent @param {{id?: string, caption?: string}} [opts] */
  constructor(parent, opts = {}) {
    this.list = h('ol', { class: 'ladder', id: opts.id });
    this.el = h('figure', { class: 'ladder-box' },
      opts.caption ? h('figcaption', { class: 'muted' }, opts.caption) : null, this.list);
    parent.append(this.el);
    this.rungs = [];
  }

  /**
   * @param {Rung[]} rungs
   * @param {{explained: boolean}} [verdict] the judgement of the last rung's model (the analysis's ladder):
   *   its last step is marked explained or not, as the verdict says
   */
  set(rungs, verdict) {
    this.rungs = rungs;
    this.list.dataset.explained = verdict ? String(verdict.explained) : '';
    const finite = rungs.map((r) => r.fit_percent).filter(Number.isFinite);
    const lo = Math.min(0, ...finite);                   // fit % can be negative (worse than the mean)
    this.list.replaceChildren(...rungs.map((r, i) => {
      const f = r.fit_percent;
      const prev = i > 0 ? rungs[i - 1].fit_percent : null;
      const width = Number.isFinite(f) ? (100 * (f - lo)) / (100 - lo) : 0;
      const delta = Number.isFinite(f) && Number.isFinite(prev)
        ? h('span', { class: f >= prev ? 'ladder-delta up' : 'ladder-delta down' },
          `${f >= prev ? '+' : '−'}${Math.abs(f - prev).toFixed(1)} points`) : null;
      const label = i === 0 ? 'nominal model' : `+ ${effectName(r.step)}`;
      return h('li', { dataset: { step: r.step, fit: Number.isFinite(f) ? f.toFixed(3) : '' } },
        h('span', { class: 'ladder-label' }, label),
        h('span', { class: 'ladder-track', 'aria-hidden': 'true' },
          h('span', { class: 'ladder-bar', style: `width: ${Math.max(0, Math.min(100, width)).toFixed(1)}%` })),
        h('span', { class: 'ladder-value' }, Number.isFinite(f) ? `fit ${pct(f)}` : 'computing …'),
        delta,
        verdict && i === rungs.length - 1 ? h('span', { class: verdict.explained ? 'badge found ladder-verdict' : 'badge ladder-verdict' },
          verdict.explained ? 'explains the record within its noise' : 'still not explained') : null);
    }));
  }

  destroy() { this.el.remove(); }
}
