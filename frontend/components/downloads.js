// Download buttons for every session format, each with its own progress bar and error.

import { h, showError, clearError, progressBar, bytes, saveBlob } from './feedback.js';

export const FORMATS = [
  ['csv', 'CSV'], ['parquet', 'Parquet'], ['mat', 'MAT'], ['toml', 'rig TOML'],
];

/**
 * @param {import('../app.js').AppContext} ctx @param {string} sessionId
 * @param {{compact?: boolean}} [opts]
 * @returns {HTMLElement}
 */
export function downloadButtons(ctx, sessionId, opts = {}) {
  const err = h('p', { class: 'error-text', role: 'alert' });
  const bars = h('span', { class: 'bars' });
  const box = h('div', { class: 'actions downloads', role: 'group', 'aria-label': `download session ${sessionId.slice(0, 8)}` });
  for (const [fmt, label] of FORMATS) {
    const b = h('button', { type: 'button', 'data-format': fmt, title: `download as ${label}` }, opts.compact ? label : `⤓ ${label}`);
    b.addEventListener('click', async () => {
      clearError(err);
      b.disabled = true;
      const bar = progressBar(bars, `preparing ${label}`);
      bar.set(null, `preparing ${label} …`);
      try {
        const { blob, filename } = await ctx.api.download(`/api/sessions/${sessionId}/download`, {
          query: { format: fmt },
          onProgress: (got, total) => bar.set(total ? got / total : null, `${label}: ${bytes(got)}${total ? ` of ${bytes(total)}` : ''}`),
        });
        saveBlob(blob, filename);
        bar.done(`${filename}: ${bytes(blob.size)}`);
      } catch (e) {
        bar.fail();
        showError(err, e);
      } finally {
        b.disabled = false;
      }
    });
    box.append(b);
  }
  box.append(bars);
  return h('div', {}, box, err);
}
