// Data integrity shown: the samples a session lost (its gap rows: from, to, how many, why — e.g.
// `overflow`), in words for the replay and analysis pages and the sessions list, and as grey
// stretches on the analysis plots. Reads what the session API has: `gaps` (list) and `samples_lost`
// (sum) on GET /api/sessions/{id}; on the list's items whichever of `samples_lost` / `gaps` (a count
// or a list) is there, else "–" (older servers do not say).

import { h } from './feedback.js';

/** @param {any} s a session (detail or list item) @returns {{lost: number|null, gaps: any[]|null, count: number|null}} */
export function lossOf(s) {
  const gaps = Array.isArray(s?.gaps) ? s.gaps : null;
  const count = gaps ? gaps.length : (Number.isFinite(s?.gaps) ? s.gaps : null);
  let lost = Number.isFinite(s?.samples_lost) ? s.samples_lost : null;
  if (lost == null && gaps) lost = gaps.reduce((a, g) => a + (g.samples_lost ?? 0), 0);
  return { lost, gaps, count };
}

/** "3600 samples lost in 1 gap: 2.80–6.40 s (overflow)" or "no samples lost". */
export function lossText(s) {
  const { lost, gaps, count } = lossOf(s);
  if (lost == null) return 'not known';
  if (!lost && !count) return 'no samples lost';
  const n = count ?? 0;
  const where = (gaps || []).slice(0, 3).map((g) => `${fmtT(g.t_from)}–${fmtT(g.t_to)} s${g.reason ? ` (${g.reason})` : ''}`);
  return `${lost} sample${lost === 1 ? '' : 's'} lost${n ? ` in ${n} gap${n > 1 ? 's' : ''}` : ''}`
    + `${where.length ? `: ${where.join('; ')}${gaps.length > 3 ? ' …' : ''}` : ''}`;
}

/** A line for a page's header: warning-coloured when anything was lost. */
export function lossLine(s, id) {
  const { lost } = lossOf(s);
  return h('p', { id, class: lost ? 'warning integrity' : 'muted integrity', dataset: { lost: String(lost ?? '') } },
    lost ? `Data integrity: ${lossText(s)}. The plots leave those stretches empty (a gap, not a line).` : `Data integrity: ${lossText(s)}.`);
}

/** The gaps as time windows for shading ({t0, t1, label}). */
export function gapWindows(s) {
  return (lossOf(s).gaps || []).filter((g) => Number.isFinite(g.t_from) && Number.isFinite(g.t_to))
    .map((g) => ({ t0: g.t_from, t1: g.t_to, label: `${g.samples_lost} lost${g.reason ? ` (${g.reason})` : ''}` }));
}

function fmtT(t) { return Number.isFinite(t) ? t.toFixed(2) : '?'; }
