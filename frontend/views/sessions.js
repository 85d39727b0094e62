// Sessions page: list with filters, replay, download in every format, delete, import,
// and "compare two" (overlay aligned on their first setpoint step).

import { h, showError, clearError, progressBar, bytes } from '../components/feedback.js';
import { lossOf, lossText } from '../components/integrity.js';
import { downloadButtons } from '../components/downloads.js';

export const title = 'Sessions';
const PAGE = 20;

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx */
export function mount(root, ctx, params, query) {
  const page = new SessionsPage(root, ctx, query);
  page.init();
  return { unmount: () => page.destroy() };
}

class SessionsPage {
  constructor(root, ctx, query) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.offset = 0;
    this.selected = [];
    this.rig = h('select', { id: 'f-rig', name: 'rig' }, h('option', { value: '' }, 'any'));
    this.kind = h('select', { id: 'f-kind', name: 'kind' }, ...[['', 'any'], ['live', 'live'], ['imported', 'imported'], ['replay', 'replay']]
      .map(([v, l]) => h('option', { value: v }, l)));
    this.since = h('input', { id: 'f-since', name: 'since', type: 'datetime-local' });
    this.until = h('input', { id: 'f-until', name: 'until', type: 'datetime-local' });
    this.listErr = h('p', { id: 'list-error', class: 'error-text', role: 'alert' });
    this.filters = h('form', { class: 'filters', role: 'search', 'aria-label': 'filter sessions', novalidate: true },
      h('div', {}, h('label', { for: 'f-rig' }, 'Rig'), this.rig),
      h('div', {}, h('label', { for: 'f-kind' }, 'Kind'), this.kind),
      h('div', {}, h('label', { for: 'f-since' }, 'Started after'), this.since),
      h('div', {}, h('label', { for: 'f-until' }, 'Started before'), this.until),
      h('div', {}, h('button', { type: 'submit', class: 'primary' }, 'Filter')));
    this.compareBtn = h('button', { type: 'button', id: 'compare', disabled: true }, 'Compare the two selected');
    this.compareInfo = h('span', { class: 'muted', 'aria-live': 'polite' }, 'Tick two sessions to compare them.');
    this.tbody = h('tbody');
    this.table = h('table', { class: 'list', id: 'sessions-table' },
      h('caption', { class: 'muted' }, 'Sessions, newest first'),
      h('thead', {}, h('tr', {}, ...['Compare', 'Started', 'Rig', 'Kind', 'Controller', 'Duration (s)', 'Samples', 'Lost', 'End', 'Open', 'Download', '']
        .map((t) => h('th', { scope: 'col' }, t)))),
      this.tbody);
    this.pageInfo = h('span', { 'aria-live': 'polite' });
    this.prev = h('button', { type: 'button' }, '← newer');
    this.next = h('button', { type: 'button' }, 'older →');

    this.csv = h('input', { id: 'imp-csv', name: 'measurement', type: 'file', accept: '.csv,text/csv', required: true });
    this.rigToml = h('input', { id: 'imp-rig', name: 'rig', type: 'file', accept: '.toml' });
    this.rigName = h('select', { id: 'imp-rig-name', name: 'rig_name' }, h('option', { value: '' }, '— or a built-in rig —'));
    this.impErr = h('p', { id: 'import-error', class: 'error-text', role: 'alert' });
    this.impBars = h('div');
    this.impDone = h('p', { id: 'import-done', class: 'row', 'aria-live': 'polite' });
    this.importForm = h('form', { class: 'import', novalidate: true, 'aria-labelledby': 'imp-h' },
      h('div', { class: 'grid2' },
        h('label', { for: 'imp-csv' }, 'Measurement (CSV)'), this.csv,
        h('label', { for: 'imp-rig' }, 'Rig file (TOML)'), this.rigToml,
        h('label', { for: 'imp-rig-name' }, 'Built-in rig'), this.rigName),
      h('p', { class: 'help' }, 'The spec\'s CSV format; every problem is reported with its line and column.'),
      h('div', { class: 'row' }, h('button', { type: 'submit', class: 'primary', id: 'imp-submit', 'data-operator': true }, 'Import')),
      this.impBars, this.impDone, this.impErr);

    root.append(
      h('section', { class: 'panel', 'aria-labelledby': 'sess-h' }, h('h2', { id: 'sess-h' }, 'Sessions'),
        this.filters, this.listErr,
        h('div', { class: 'row' }, this.compareBtn, this.compareInfo),
        this.table, h('div', { class: 'pager' }, this.prev, this.pageInfo, this.next)),
      h('section', { class: 'panel', 'aria-labelledby': 'imp-h' }, h('h2', { id: 'imp-h' }, 'Import a measurement'), this.importForm));

    this.filters.addEventListener('submit', (e) => { e.preventDefault(); this.offset = 0; this.load(); });
    this.prev.addEventListener('click', () => { this.offset = Math.max(0, this.offset - PAGE); this.load(); });
    this.next.addEventListener('click', () => { this.offset += PAGE; this.load(); });
    this.compareBtn.addEventListener('click', () => ctx.router.go(`/compare/${this.selected[0]}/${this.selected[1]}`));
    this.importForm.addEventListener('submit', (e) => { e.preventDefault(); this.import(); });
  }

  async init() {
    try {
      const rigs = await this.ctx.rigs();
      for (const r of rigs) {
        this.rig.append(h('option', { value: r.name }, r.name));
        this.rigName.append(h('option', { value: r.name }, r.name));
      }
    } catch (e) { showError(this.listErr, e); }
    this.load();
  }

  async load() {
    clearError(this.listErr, this.filters);
    const iso = (v) => (v ? new Date(v).toISOString() : undefined);
    try {
      const r = await this.api.get('/api/sessions', { rig: this.rig.value, kind: this.kind.value,
        since: iso(this.since.value), until: iso(this.until.value), limit: PAGE, offset: this.offset });
      this.render(r);
    } catch (e) { showError(this.listErr, e, this.filters); }
  }

  render(r) {
    this.tbody.replaceChildren(...r.items.map((s) => this.row(s)));
    if (!r.items.length) this.tbody.append(h('tr', {}, h('td', { colspan: 12, class: 'muted' }, 'No sessions match.')));
    const last = Math.min(r.total, r.offset + r.items.length);
    this.pageInfo.textContent = r.total ? `${r.offset + 1}–${last} of ${r.total}` : '0 sessions';
    this.prev.disabled = r.offset === 0;
    this.next.disabled = last >= r.total;
  }

  row(s) {
    const id = s.id;
    const check = h('input', { type: 'checkbox', 'aria-label': `compare session ${id.slice(0, 8)}`, checked: this.selected.includes(id) });
    check.addEventListener('change', () => this.toggle(id, check.checked));
    const del = h('button', { type: 'button', 'data-operator': true, title: 'delete this session (operator)', 'aria-label': `delete session ${id.slice(0, 8)}` }, 'Delete');
    const err = h('span', { class: 'error-text', role: 'alert' });
    del.addEventListener('click', async () => {
      if (!confirm(`Delete session ${id.slice(0, 8)} and all its samples?`)) return;
      clearError(err);
      try { await this.api.del(`/api/sessions/${id}`); this.load(); } catch (e) { showError(err, e); }
    });
    const started = s.started_at ? new Date(s.started_at) : null;
    const recording = s.end_reason == null;
    return h('tr', { 'data-session': id },
      h('td', {}, check),
      h('td', {}, started ? started.toLocaleString() : '–'),
      h('td', {}, s.rig ?? '–'),
      h('td', {}, s.kind ?? '–'),
      h('td', {}, s.controller ?? '–'),
      h('td', { class: 'num' }, s.duration != null ? s.duration.toFixed(1) : '–'),
      h('td', { class: 'num' }, s.n_samples ?? '–'),
      lostCell(s),
      h('td', {}, recording ? 'recording …' : s.end_reason),
      h('td', {}, h('div', { class: 'actions' },
        h('a', { class: 'button', href: `#/replay/${id}`, 'aria-label': `replay session ${id.slice(0, 8)}` }, 'Replay'),
        h('a', { class: 'button', href: `#/analysis/${id}`, 'aria-label': `analyse session ${id.slice(0, 8)}`,
          title: 'compare the model with this run and find what it misses' }, 'Analyse'))),
      h('td', {}, downloadButtons(this.ctx, id, { compact: true })),
      h('td', {}, del, err));
  }

  toggle(id, on) {
    this.selected = this.selected.filter((x) => x !== id);
    if (on) this.selected.push(id);
    if (this.selected.length > 2) {
      const drop = this.selected.shift();
      const box = this.tbody.querySelector(`tr[data-session="${drop}"] input[type=checkbox]`);
      if (box) box.checked = false;
    }
    this.compareBtn.disabled = this.selected.length !== 2;
    this.compareInfo.textContent = this.selected.length === 2
      ? `${this.selected[0].slice(0, 8)} and ${this.selected[1].slice(0, 8)}`
      : 'Tick two sessions to compare them.';
  }

  async import() {
    clearError(this.impErr, this.importForm);
    this.impDone.replaceChildren();
    const form = new FormData();
    const csv = this.csv.files[0];
    if (!csv) { showError(this.impErr, new Error('choose the measurement CSV file')); this.csv.setAttribute('aria-invalid', 'true'); return; }
    form.append('measurement', csv);
    if (this.rigToml.files[0]) form.append('rig', this.rigToml.files[0]);
    else if (this.rigName.value) form.append('rig_name', this.rigName.value);
    const bar = progressBar(this.impBars, `uploading ${csv.name}`);
    bar.set(0);
    try {
      const r = await this.api.upload('/api/sessions/import', form, {
        onProgress: (sent, total) => bar.set(total ? sent / total : null,
          sent >= total ? `checking ${csv.name} …` : `uploading ${csv.name}: ${bytes(sent)} of ${bytes(total)}`),
      });
      bar.done(`imported as session ${r.id.slice(0, 8)}`);
      this.impDone.replaceChildren(`Imported ${csv.name} as session ${r.id.slice(0, 8)}.`,
        h('a', { class: 'button', id: 'import-analyse', href: `#/analysis/${r.id}` }, 'Analyse it'),
        h('a', { class: 'button', href: `#/replay/${r.id}` }, 'Replay it'));
      this.ctx.toast(`imported ${csv.name} as session ${r.id.slice(0, 8)}`);
      this.offset = 0;
      this.load();
    } catch (e) {
      bar.fail();
      showError(this.impErr, e, this.importForm);
    }
  }

  destroy() {}
}

/** The samples a session lost (its gaps), "–" when the list does not say. */
function lostCell(s) {
  const { lost } = lossOf(s);
  return h('td', { class: `num${lost ? ' lost' : ''}`, title: lossText(s), 'data-lost': lost ?? '' },
    lost == null ? '–' : String(lost));
}
