// Measured against model, one plot per output channel, with the failure windows shaded:
// the stretches where the model's prediction error leaves the noise band (the server's
// `failures`, each naming its channels). A playhead marks the time the 3D view shows.

import { Plot, TimeLink } from './plot.js';
import { channel } from './physics.js';

export const COLORS = { meas: '#1f5fbf', nominal: '#5c6b7a', model: '#d9480f' };
const SHADE = 'rgba(179, 20, 27, 0.13)';
const SHADE_EDGE = 'rgba(179, 20, 27, 0.55)';
const PLAYHEAD = '#1a7a34';
const FAIL = { shade: SHADE, edge: SHADE_EDGE, text: '#8a0f14' };
const GAP = { shade: 'rgba(92, 107, 122, 0.18)', edge: 'rgba(92, 107, 122, 0.6)', text: '#3d4754' };

/**
 * uPlot hooks that shade x intervals under the series and draw a playhead over them.
 * @param {() => {t0: number, t1: number, label?: string}[]} windows
 * @param {() => number|null} playhead
 */
export function shadeHooks(windows, playhead, colors = FAIL) {
  return {
    drawClear: [(u) => {
      const ws = windows();
      if (!ws.length) return;
      const { ctx, bbox } = u;
      ctx.save();
      ctx.beginPath();
      ctx.rect(bbox.left, bbox.top, bbox.width, bbox.height);
      ctx.clip();
      for (const w of ws) {
        const x0 = u.valToPos(w.t0, 'x', true);
        const x1 = u.valToPos(w.t1, 'x', true);
        ctx.fillStyle = colors.shade;
        ctx.fillRect(x0, bbox.top, Math.max(1, x1 - x0), bbox.height);
        ctx.fillStyle = colors.edge;
        ctx.fillRect(x0, bbox.top, 1, bbox.height);
        ctx.fillRect(x1, bbox.top, 1, bbox.height);
      }
      ctx.restore();
    }],
    draw: [(u) => {
      const { ctx, bbox } = u;
      const d = devicePixelRatio;
      ctx.save();
      ctx.textAlign = 'left';
      ctx.textBaseline = 'top';
      ctx.font = `600 ${11 * d}px system-ui, sans-serif`;
      for (const w of windows()) {
        if (!w.label) continue;
        const x0 = Math.max(bbox.left, u.valToPos(w.t0, 'x', true)) + 3 * d;
        const width = ctx.measureText(w.label).width;
        ctx.fillStyle = 'rgba(255, 255, 255, 0.85)';
        ctx.fillRect(x0 - 2 * d, bbox.top + 2 * d, width + 4 * d, 14 * d);
        ctx.fillStyle = colors.text;
        ctx.fillText(w.label, x0, bbox.top + 3 * d);
      }
      ctx.restore();
      const t = playhead();
      if (t == null) return;
      const x = u.valToPos(t, 'x', true);
      if (x < bbox.left || x > bbox.left + bbox.width) return;
      ctx.save();
      ctx.fillStyle = PLAYHEAD;
      ctx.fillRect(x - devicePixelRatio, bbox.top, 2 * devicePixelRatio, bbox.height);
      ctx.restore();
    }],
  };
}

/** Add hooks to a Plot's uPlot instance (uPlot keeps them in a mutable table). */
export function addHooks(plot, hooks) {
  for (const [name, fns] of Object.entries(hooks)) plot.u.hooks[name] = [...(plot.u.hooks[name] || []), ...fns];
}

export class ModelCurves {
  /**
   * @param {HTMLElement} parent @param {string[]} channels the analysis's output channels
   * @param {TimeLink} [link] the page's time axis (zoom and cursor shared with the residuals and the 3D view)
   */
  constructor(parent, channels, link = new TimeLink(), gaps = []) {
    this.link = link;
    this.gaps = gaps;             // stretches the record lost (grey, labelled with how many samples)
    this.el = document.createElement('div');
    this.el.className = 'charts analysis-curves';
    parent.append(this.el);
    this.channels = channels;
    this.failures = [];
    this.playhead = null;
    this.plots = channels.map((c) => {
      const info = channel(c);
      const p = new Plot(this.el, {
        title: `${info.symbol}: ${info.name}`,
        yLabel: `${info.symbol} (${info.unit})`,
        height: 200,
        link,
        series: [
          { key: 'nominal', label: 'nominal model', color: COLORS.nominal, dash: [5, 4], scale: info.scale },
          { key: 'model', label: 'your model', color: COLORS.model, scale: info.scale },
          { key: 'measured', label: 'measured', color: COLORS.meas, scale: info.scale },
        ],
      });
      p.el.dataset.channel = c;
      addHooks(p, shadeHooks(() => this.gaps, () => null, GAP));
      addHooks(p, shadeHooks(() => this.windowsFor(c), () => null));   // the playhead is the link's cursor
      return p;
    });
  }

  /** The failure windows that name channel c, labelled with how far the error left the band. */
  windowsFor(c) {
    return this.failures.filter((w) => !w.channels || w.channels.includes(c))
      .map((w) => ({ t0: w.t0, t1: w.t1, label: `${Math.round(w.peak_ratio)}× noise` }));
  }

  /**
   * @param {{t: number[], measured: Record<string, number[]>, baseline: Record<string, number[]>, model: Record<string, number[]>}} series
   * @param {{t0: number, t1: number, channels: string[], peak_ratio: number}[]} failures of the model shown
   * @param {Record<string, {fit_percent: number}>} [fits] per channel, for the titles
   */
  update(series, failures, fits = {}) {
    this.failures = failures || [];
    this.plots.forEach((p, j) => {
      const c = this.channels[j];
      p.setData(series.t, [series.baseline[c], series.model[c], series.measured[c]]);
      const f = fits[c]?.fit_percent;
      const n = this.windowsFor(c).length;
      p.el.dataset.failures = String(n);             // the windows this plot shades (the tests read it)
      p.readout.textContent = `${Number.isFinite(f) ? `fit ${f.toFixed(1)} %` : ''}${n ? ` · ${n} failure window${n > 1 ? 's' : ''}` : ' · within the noise'}`;
    });
  }

  /** Move the playhead (s, record clock) — the shared time cursor; null hides it. */
  setPlayhead(t, src = 'playback') {
    this.playhead = t;
    this.link.setCursor(t, src);
  }

  destroy() { for (const p of this.plots) p.destroy(); this.el.remove(); }
}
