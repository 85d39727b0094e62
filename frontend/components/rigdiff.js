// The rig file on the characterise page: the proposed corrections of an identification
// (key by key, what each explains), accepting one — or a change of one's own — into a new
// rig version (POST /api/rig-versions/{name}, operator), the unified diff it made, and the
// versions stored for the rig (GET /api/rig-versions/{name}, …/{digest} for a version's TOML).

import { h, showError, clearError } from './feedback.js';
import { fmt } from './spectrum.js';
import { acceptRigVersion, rigVersions, rigVersion } from '../api.js';

const KEYS = ['tip.mass', 'hub.inertia', 'arm.youngs_modulus', 'arm.density', 'tip.inertia', 'arm.thickness', 'arm.length'];

/** A unified diff with its added and removed lines marked. @param {string} diff */
export function diffView(diff) {
  return h('pre', { class: 'diff', id: 'rig-diff', tabindex: 0, 'aria-label': 'rig file diff' },
    ...diff.replace(/\n$/, '').split('\n').map((line) => h('span', {
      class: `diff-line ${line.startsWith('+++') || line.startsWith('---') ? 'diff-file'
        : line.startsWith('@@') ? 'diff-hunk' : line.startsWith('+') ? 'diff-add' : line.startsWith('-') ? 'diff-del' : ''}`,
    }, line || '\u00a0')));
}

export class RigFilePanel {
  /** @param {HTMLElement} parent @param {import('../app.js').AppContext} ctx */
  constructor(parent, ctx) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.res = null;
    this.rigName = null;
    this.accepted = null;
    /** @type {((version: any) => void) | null} called after a version is accepted */
    this.onAccepted = null;
    this.corr = h('div', { class: 'corrections', id: 'corrections' });
    this.keyIn = h('input', { id: 'own-key', name: 'key', type: 'text', list: 'own-keys', placeholder: 'tip.mass', 'aria-describedby': 'own-error' });
    this.valIn = h('input', { id: 'own-value', name: 'value', type: 'text', inputmode: 'decimal', placeholder: '0.13', 'aria-describedby': 'own-error' });
    this.noteIn = h('input', { id: 'own-note', name: 'note', type: 'text', placeholder: 'why (kept with the version)' });
    this.ownErr = h('p', { id: 'own-error', class: 'error-text', role: 'alert' });
    this.ownBtn = h('button', { type: 'submit', id: 'own-accept', 'data-operator': true }, 'Create a version with this change');
    this.ownForm = h('form', { class: 'own-change', novalidate: true, 'aria-labelledby': 'own-h' },
      h('h4', { id: 'own-h' }, 'Or change a key yourself'),
      h('datalist', { id: 'own-keys' }, ...KEYS.map((k) => h('option', { value: k }))),
      h('div', { class: 'grid2' }, h('label', { for: 'own-key' }, 'Rig key (dotted)'), this.keyIn,
        h('label', { for: 'own-value' }, 'New value (SI)'), this.valIn, h('label', { for: 'own-note' }, 'Note'), this.noteIn),
      h('div', { class: 'row' }, this.ownBtn), this.ownErr);
    this.ownForm.addEventListener('submit', (e) => { e.preventDefault(); this.acceptOwn(); });
    this.diffBox = h('div', { class: 'diff-box', 'aria-live': 'polite' });
    this.versErr = h('p', { class: 'error-text', role: 'alert' });
    this.versBody = h('tbody');
    this.versCaption = h('caption', { class: 'muted' }, 'Stored versions, newest first');
    this.tomlBox = h('div');
    this.versions = h('div', { class: 'versions' },
      h('h4', { id: 'versions-h' }, 'Rig versions'),
      h('table', { class: 'list', id: 'versions-table', 'aria-labelledby': 'versions-h' }, this.versCaption,
        h('thead', {}, h('tr', {}, ...['version', 'created', 'from', 'change', 'note', 'session', ''].map((s) => h('th', { scope: 'col' }, s)))),
        this.versBody),
      this.versErr, this.tomlBox);
    this.el = h('div', { class: 'rigfile' },
      h('p', { class: 'help' }, 'Accepting writes a new version of the rig file; new experiments on that rig run on it. '
        + 'Sessions keep the version they ran with.'),
      this.corr, this.ownForm, this.diffBox, this.versions);
    parent.append(this.el);
  }

  /** Show the corrections of an identification result. */
  show(res) {
    this.res = res;
    this.diffBox.replaceChildren();
    const c = res.corrections || {};
    const props = c.proposals || [];
    const head = h('p', { class: c.consistent ? 'ok-text' : 'strong', id: 'corrections-note' }, c.note ?? '');
    this.corr.replaceChildren(h('h4', {}, `Proposed corrections to ${res.rig}`), head,
      ...props.map((p, i) => this.proposal(p, i)));
    if (!props.length) {
      this.corr.append(h('p', { class: 'muted' }, c.consistent
        ? 'Nothing to correct: the rig file explains this record within its uncertainty.'
        : 'No single key or pair of keys explains the difference; see the comparison above.'));
    }
    if (c.effects?.length) {
      this.corr.append(h('h4', {}, 'Physics without a rig-file key'),
        h('p', { class: 'help' }, 'Found in the record but not something the rig file holds; give these to the simulator (its effects) or let the analysis page test them.'),
        h('ul', { class: 'effects', id: 'effects-list' }, ...c.effects.map((e) => h('li', {}, h('code', {}, e.effect), ` — ${e.text}`))));
    }
    this.loadVersions(res.rig);
  }

  proposal(p, i) {
    const err = h('p', { class: 'error-text', role: 'alert', id: `proposal-${i}-error` });
    const btn = h('button', { type: 'button', class: 'primary accept', 'data-operator': true, 'data-proposal': String(i), 'aria-describedby': `proposal-${i}-error` },
      `Accept: new version of ${this.res.rig}`);
    btn.addEventListener('click', () => this.accept(p.updates, p.text, err, btn));
    const keys = Object.keys(p.updates);
    return h('article', { class: 'proposal', 'data-proposal': String(i) },
      h('p', { class: 'strong' }, `${i + 1}. ${p.text}`),
      h('table', { class: 'metrics' },
        h('thead', {}, h('tr', {}, ...['key', 'rig file', 'proposed', '± sd'].map((s) => h('th', { scope: 'col' }, s)))),
        h('tbody', {}, ...keys.map((k) => h('tr', {}, h('th', { scope: 'row' }, h('code', {}, k)),
          h('td', {}, fmt(p.from?.[k], 5)), h('td', {}, fmt(p.updates[k], 5)), h('td', {}, fmt(p.sd?.[k], 2)))))),
      p.explains?.length ? h('table', { class: 'metrics' },
        h('caption', { class: 'muted' }, `χ² ${fmt(this.res.corrections.chi2_nominal, 3)} → ${fmt(p.chi2, 3)}`),
        h('thead', {}, h('tr', {}, ...['explains', 'measured', 'model now', 'after'].map((s) => h('th', { scope: 'col' }, s)))),
        h('tbody', {}, ...p.explains.map((e) => h('tr', {}, h('th', { scope: 'row' }, e.label),
          h('td', {}, `${fmt(e.measured, 5)} ± ${fmt(e.sd, 2)} ${e.unit}`), h('td', {}, `${fmt(e.before, 5)} ${e.unit}`),
          h('td', {}, `${fmt(e.after, 5)} ${e.unit}`))))) : null,
      h('div', { class: 'row' }, btn), err);
  }

  async acceptOwn() {
    clearError(this.ownErr, this.ownForm);
    if (!this.res) { showError(this.ownErr, new Error('identify a session first: the change is made to the rig it ran with')); return; }
    const key = this.keyIn.value.trim();
    const raw = this.valIn.value.trim();
    const num = Number(raw);
    const value = raw !== '' && Number.isFinite(num) ? num : raw;   // the server says what a key accepts
    const ok = await this.accept({ [key]: value }, this.noteIn.value.trim(), this.ownErr, this.ownBtn);
    if (!ok && this.lastError) {
      // the server names the key for a bad value, only "body" for a key the rig has not got
      const bad = this.lastError.field === key ? this.valIn : this.keyIn;
      bad.setAttribute('aria-invalid', 'true');
    }
  }

  /** @returns {Promise<boolean>} */
  async accept(updates, note, errEl, btn) {
    clearError(errEl);
    this.lastError = null;
    btn.disabled = true;
    try {
      const v = await acceptRigVersion(this.api, this.res.rig,
        { updates, session_id: this.res.session_id, note: note || '' });
      this.accepted = v;
      this.diffBox.replaceChildren(h('h4', {}, `New version ${v.digest} of ${v.name ?? this.res.rig} (from ${v.parent ?? '–'})`),
        v.diff ? diffView(v.diff) : h('p', { class: 'muted' }, 'The change gives the same rig file: no new content.'));
      this.ctx.toast(`rig ${this.res.rig}: version ${String(v.digest).slice(0, 12)} accepted`);
      await this.loadVersions(this.res.rig);
      this.onAccepted?.(v);
      return true;
    } catch (e) {
      this.lastError = e;
      showError(errEl, e);
      return false;
    } finally {
      btn.disabled = false;
    }
  }

  async loadVersions(name) {
    clearError(this.versErr);
    this.rigName = name;
    try {
      const r = await rigVersions(this.api, name);
      if (this.rigName !== name) return;
      this.versCaption.textContent = r.versions.length
        ? `Stored versions of ${name}, newest first; current: ${r.current ?? 'the rig file as loaded'}`
        : `No versions of ${name} stored yet: experiments use the rig file as loaded.`;
      this.versBody.replaceChildren(...r.versions.map((v) => this.versionRow(name, v, r.current)));
      this.versBody.parentElement.classList.toggle('empty', !r.versions.length);
      this.el.dataset.versions = String(r.versions.length);
    } catch (e) { showError(this.versErr, e); }
  }

  versionRow(name, v, current) {
    const show = h('button', { type: 'button', 'aria-label': `show the TOML of version ${v.digest}` }, 'TOML');
    show.addEventListener('click', async () => {
      clearError(this.versErr);
      try {
        const full = await rigVersion(this.api, name, v.digest);
        this.tomlBox.replaceChildren(h('h4', {}, `${name} version ${v.digest}`), h('pre', { class: 'diff', tabindex: 0 }, full.toml));
      } catch (e) { showError(this.versErr, e); }
    });
    const upd = v.updates && Object.keys(v.updates).length
      ? Object.entries(v.updates).map(([k, x]) => `${k} = ${x}`).join(', ') : 'base';
    const when = v.created_at ? new Date(v.created_at).toLocaleString() : '–';
    return h('tr', { 'data-digest': v.digest, class: v.digest === current ? 'current' : '' },
      h('td', {}, h('code', {}, v.digest), v.digest === current ? h('strong', {}, ' (current)') : null),
      h('td', {}, when), h('td', {}, v.parent ? h('code', {}, v.parent) : '–'), h('td', {}, upd),
      h('td', {}, v.note ?? ''), h('td', {}, v.source?.session_id ? String(v.source.session_id).slice(0, 8) : '–'), h('td', {}, show));
  }

  destroy() { this.el.remove(); }
}
