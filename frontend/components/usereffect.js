// "Write your own effect" on the analysis page (issue 15, spec §3.1–§3.2). When the library does
// not explain the record, it shows what is left (the share of the nominal model's error, the worst
// channels) and the terms the data supports; the editor takes an effect — expression, where it
// enters, parameters with bounds — and checks it as the user types through POST /api/effects/check,
// which runs the effect-file parser (never eval) and names the field, token and column at fault.
// "Fit" hands the effect file to the page, which analyses the session again with it: the effect is
// fitted, screened and laddered like a library effect (user:NAME). "Save into a new rig version"
// (operator) stores it, at its fitted values, as an [effect.NAME] table of the rig: every later
// analysis of that rig starts from it.

import { h, showError, clearError } from './feedback.js';
import { currentRole, operatorOnly } from './roles.js';
import { channel, num, pct } from './physics.js';

const CHECK_DEBOUNCE_MS = 250;
const ENTERS = {
  flexible_arm: [['hub_torque', 'a torque at the hub (N m), added to the motor torque'],
    ['delivered_torque', 'added to the commanded torque: the torque delivered']],
  scara: [['joint1_torque', 'a torque at joint 1'], ['joint2_torque', 'a torque at joint 2'], ['joint3_force', 'a force on the quill']],
};

/**
 * @typedef {{name: string, value: string, lo: string, hi: string}} ParamRow
 * @typedef {{name: string, physics: string, enters: string, expression: string, params: ParamRow[]}} Draft
 */

/** @returns {Draft} */
export function emptyDraft(kind) {
  return { name: 'my_effect', physics: '', enters: ENTERS[kind]?.[0]?.[0] ?? 'hub_torque', expression: '',
    params: [{ name: 'c', value: '0', lo: '-1', hi: '1' }] };
}

export class UserEffectPanel {
  /**
   * @param {HTMLElement} parent
   * @param {{api: any, sid: string, rig: string, kind: string, result: any, draft?: Draft,
   *          onFit: (toml: string, draft: Draft) => void}} opts
   */
  constructor(parent, opts) {
    Object.assign(this, opts);
    this.draft = structuredClone(opts.draft ?? fromResult(opts.result) ?? emptyDraft(opts.kind));
    this.seq = 0;
    this.checked = null;           // the server's last answer for the current draft
    this.timer = null;
    const r = this.result;
    const fitted = this.fittedHere();

    this.state = h('p', { id: 'ue-check', class: 'state', role: 'status', 'aria-live': 'polite' });
    this.err = h('p', { id: 'ue-error', class: 'error-text', role: 'alert' });
    this.where = h('p', { id: 'ue-where', class: 'muted', hidden: true });
    this.paramsBox = h('div', { class: 'grid-params', id: 'ue-params',
      style: 'display: grid; grid-template-columns: repeat(4, minmax(5em, 9em)) auto; gap: 4px 8px; align-items: center' });
    this.nameIn = h('input', { id: 'ue-name', name: 'name', value: this.draft.name, autocomplete: 'off', spellcheck: 'false' });
    this.physicsIn = h('input', { id: 'ue-physics', name: 'physics', value: this.draft.physics, size: 40 });
    this.entersIn = h('select', { id: 'ue-enters', name: 'enters' },
      ...this.enterOptions().map(([v, words]) => h('option', { value: v, title: words }, v)));
    this.entersIn.value = this.draft.enters;
    this.exprIn = h('input', { id: 'ue-expression', name: 'expression', value: this.draft.expression, size: 44,
      autocomplete: 'off', spellcheck: 'false', placeholder: '-c * theta_dot * abs(theta_dot)',
      'aria-describedby': 'ue-error ue-grammar', style: 'font-family: monospace' });
    this.fitBtn = h('button', { type: 'button', id: 'ue-fit', class: 'primary', disabled: true }, 'Fit on this session');
    this.saveBtn = operatorOnly(h('button', { type: 'button', id: 'ue-save', disabled: true }, 'Save into a new rig version'));
    this.saveWhy = h('span', { class: 'muted', id: 'ue-save-why' });
    this.saved = h('p', { id: 'ue-saved', class: 'ok-text', role: 'status' });
    const addBtn = h('button', { type: 'button', id: 'ue-add-param' }, 'Add a parameter');

    const form = h('form', { id: 'ue-form', class: 'ue-form', novalidate: true },
      h('div', { class: 'grid3', style: 'grid-template-columns: auto minmax(10em, 28em) 1fr' },
        h('label', { for: 'ue-name' }, 'Name'), this.nameIn, h('span', { class: 'muted' }, 'its id will be user:NAME'),
        h('label', { for: 'ue-physics' }, 'Physics'), this.physicsIn, h('span', { class: 'muted' }, 'in words (optional)'),
        h('label', { for: 'ue-enters' }, 'Enters'), this.entersIn, h('span', { class: 'muted', id: 'ue-enters-words' }),
        h('label', { for: 'ue-expression' }, 'Expression'), this.exprIn, this.where),
      h('p', { class: 'help', id: 'ue-grammar' }, 'Grammar (spec §3.2): numbers, your parameters, ',
        h('code', {}, this.kind === 'scara' ? 't theta1 theta2 d3 theta1_dot theta2_dot d3_dot tau1 tau2 f3'
          : 't theta theta_dot torque q1…qN q1_dot…qN_dot eps1…epsN'),
        ', + − * / ** and parentheses, ', h('code', {}, 'sin cos tan exp log sqrt abs sign tanh min max'),
        '. The expression is the whole term: it is added where it enters. SI units.'),
      h('p', { class: 'muted' }, 'Parameters: the value the fit starts from, and the bounds it stays within.'),
      this.paramsBox, h('div', { class: 'row' }, addBtn),
      this.state, this.err,
      h('div', { class: 'row' }, this.fitBtn, this.saveBtn, this.saveWhy), this.saved);
    this.form = form;

    const left = [];
    if (!r.explained && r.unexplained && typeof r.unexplained === 'object') {
      const u = r.unexplained;
      left.push(h('p', { id: 'ue-remaining' }, 'The model with what the library found still leaves ',
        h('strong', {}, `${Math.round(100 * u.remaining)} %`), ' of the nominal model’s error, worst in ',
        (u.channels ?? []).map((c) => `${channel(c).symbol} (${channel(c).name})`).join(', ') || '–', '.'));
      const terms = u.terms ?? [];
      left.push(terms.length
        ? h('ol', { id: 'ue-terms', class: 'candidates' }, ...terms.map((t, i) => this.termItem(t, i)))
        : h('p', { id: 'ue-terms', class: 'muted' }, 'No term of the dictionary is significant on this record: write the physics you suspect.'));
    }
    if (fitted) {
      left.push(h('p', { id: 'ue-fitted', class: r.explained ? 'ok-text' : 'muted' },
        `Fitted on this session: ${fitted.effect} (${Object.entries(fitted.params).map(([k, v]) => `${k} = ${num(v)}`).join(', ')})`,
        fitted.inVerdict ? ` — in the verdict; the model now ${r.explained ? 'explains the record within its noise' : `fits ${pct(lastFit(r))}`}.` : ' — not significant on this record.'));
    }
    const body = h('div', {}, ...left, form);
    const heading = h('h2', { id: 'ue-h' }, 'Write your own effect');
    const help = h('p', { class: 'help' }, 'Physics the library lacks: write the term, fit it on this session like a library effect, and keep it in the rig.');
    this.el = h('section', { class: 'panel', id: 'user-effect', 'aria-labelledby': 'ue-h', dataset: { state: 'idle' } },
      heading, help, r.explained && !fitted
        ? h('details', { id: 'ue-details' }, h('summary', {}, 'The model explains this record; write an effect anyway'), body)
        : body);
    parent.append(this.el);

    this.renderParams();
    form.addEventListener('input', () => this.changed());
    form.addEventListener('change', () => this.changed());
    form.addEventListener('submit', (e) => e.preventDefault());
    addBtn.addEventListener('click', () => { this.read(); this.draft.params.push({ name: '', value: '0', lo: '-1', hi: '1' }); this.renderParams(); this.changed(); });
    this.fitBtn.addEventListener('click', () => this.fit());
    this.saveBtn.addEventListener('click', () => this.save());
    this.updateSave();
    if (this.draft.expression) this.check();
  }

  enterOptions() {
    const chans = Object.keys(this.result.baseline?.channels ?? {});
    return [...(ENTERS[this.kind] ?? ENTERS.flexible_arm), ...chans.map((c) => [c, `added to the measured ${c}`])];
  }

  /** The user effect of this editor as the current result fitted it (null: not in this analysis). */
  fittedHere() {
    const id = `user:${this.draft.name}`;
    if (!this.result.user_effects?.ids?.includes(id)) return null;
    const inVerdict = this.result.verdict.includes(id);
    const src = inVerdict ? this.result.effects.find((e) => e.effect === id) : this.result.candidates.find((c) => c.effect === id);
    return src ? { effect: id, params: src.params, inVerdict } : null;
  }

  termItem(t, i) {
    const use = h('button', { type: 'button', class: 'ue-use-term', dataset: { index: i } }, 'Start from this term');
    use.addEventListener('click', () => this.fromTerm(t, i));
    const sd = Number.isFinite(t.uncertainty) ? ` ± ${num(t.uncertainty, 2)}` : '';
    return h('li', { class: 'candidate', dataset: { expression: t.expression } },
      h('p', {}, h('code', {}, `${num(t.coefficient)}${sd} · ${t.expression}`), ` into ${t.enters}: removes `,
        `${Math.round(100 * t.error_reduction)} % of what is left. `, h('span', { class: 'muted' }, t.physics ?? '')),
      use);
  }

  fromTerm(t, i) {
    const m = /bounds = \{ c = \[([^,\]]+), ([^\]]+)\]/.exec(t.effect_file ?? '');
    const lo = m ? m[1].trim() : String(-Math.abs(200 * t.coefficient));
    const hi = m ? m[2].trim() : String(Math.abs(200 * t.coefficient));
    this.draft = { name: `term${i + 1}`, physics: t.physics ?? '', enters: t.enters, expression: `c * (${t.expression})`,
      params: [{ name: 'c', value: String(t.coefficient), lo, hi }] };
    this.nameIn.value = this.draft.name;
    this.physicsIn.value = this.draft.physics;
    this.entersIn.value = this.draft.enters;
    this.exprIn.value = this.draft.expression;
    this.renderParams();
    this.changed();
  }

  renderParams() {
    const head = ['parameter', 'start value', 'low bound', 'high bound', ''].map((x) => h('span', { class: 'muted' }, x));
    const rows = this.draft.params.flatMap((p, i) => {
      const field = { name: `pname.${i}`, value: `params.${p.name}`, lo: `bounds.${p.name}`, hi: `bounds.${p.name}` };
      const cell = (key, label) => h('input', { id: `ue-p${i}-${key}`, name: field[key],
        value: p[key], 'aria-label': `${label} of parameter ${i + 1}`, dataset: { row: i, key },
        inputmode: key === 'name' ? 'text' : 'decimal', autocomplete: 'off', size: 8 });
      const rm = h('button', { type: 'button', class: 'ue-rm-param', style: 'justify-self: start',
        'aria-label': `remove parameter ${i + 1}` }, '×');
      rm.addEventListener('click', () => { this.read(); this.draft.params.splice(i, 1); this.renderParams(); this.changed(); });
      return [cell('name', 'name'), cell('value', 'start value'), cell('lo', 'low bound'), cell('hi', 'high bound'), rm];
    });
    this.paramsBox.replaceChildren(...head, ...rows);
  }

  /** The draft from the form's fields. */
  read() {
    this.draft.name = this.nameIn.value.trim();
    this.draft.physics = this.physicsIn.value;
    this.draft.enters = this.entersIn.value;
    this.draft.expression = this.exprIn.value;
    for (const input of this.paramsBox.querySelectorAll('input')) {
      const row = this.draft.params[Number(input.dataset.row)];
      if (row) row[input.dataset.key] = input.value.trim();
    }
    // the value and bound fields are named after their parameter, so an error naming params.c finds them
    this.draft.params.forEach((p, i) => {
      for (const key of ['value', 'lo', 'hi']) {
        const el = this.paramsBox.querySelector(`#ue-p${i}-${key}`);
        if (el) el.name = `${key === 'value' ? 'params' : 'bounds'}.${p.name}`;
      }
    });
    return this.draft;
  }

  changed() {
    this.read();
    this.checked = null;
    this.fitBtn.disabled = true;
    this.updateSave();
    this.el.dataset.state = 'editing';
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.check(), CHECK_DEBOUNCE_MS);
  }

  body() {
    const d = this.draft;
    const number = (s) => (s === '' || s == null ? s : (Number.isFinite(Number(s)) ? Number(s) : s));
    return { session: this.sid, name: d.name, physics: d.physics, enters: d.enters, expression: d.expression,
      params: Object.fromEntries(d.params.filter((p) => p.name).map((p) => [p.name, number(p.value)])),
      bounds: Object.fromEntries(d.params.filter((p) => p.name).map((p) => [p.name, [number(p.lo), number(p.hi)]])) };
  }

  /** Ask the server's parser about the draft; only the newest answer counts. */
  async check() {
    const seq = ++this.seq;
    this.el.dataset.state = 'checking';
    this.state.textContent = 'checking …';
    let out;
    try {
      out = await this.api.post('/api/effects/check', this.body());
    } catch (e) {
      if (seq !== this.seq) return;
      this.el.dataset.state = 'error';
      this.state.textContent = '';
      showError(this.err, e);
      return;
    }
    if (seq !== this.seq || this.closed) return;
    clearError(this.err, this.form);
    this.where.hidden = true;
    if (out.valid) {
      this.checked = out;
      this.el.dataset.state = 'valid';
      this.state.textContent = `Valid: ${out.id}, in ${out.symbols.join(', ') || 'no symbol'}; parameters ${out.params.join(', ') || 'none'}.`;
      this.fitBtn.disabled = false;
    } else {
      const e = out.errors[0];
      this.el.dataset.state = 'invalid';
      this.el.dataset.field = e.field ?? '';
      this.state.textContent = '';
      this.err.textContent = e.message;
      this.markField(e);
    }
    this.updateSave();
  }

  /** aria-invalid on the field the parser named; for the expression, the token at its column. */
  markField(e) {
    const f = e.field ?? '';
    let el = null;
    if (f.startsWith('params.') || f.startsWith('bounds.')) {
      el = [...this.form.querySelectorAll('input')].filter((i) => i.name === f);
      if (!el.length) el = [...this.paramsBox.querySelectorAll('input[data-key=name]')].filter((i) => i.value === f.split('.')[1]);
    } else if (f === 'pname') el = [...this.paramsBox.querySelectorAll('input[data-key=name]')];
    else el = [this.form.querySelector(`[name="${CSS.escape(f)}"]`)].filter(Boolean);
    for (const i of el) { i.setAttribute('aria-invalid', 'true'); i.setAttribute('aria-errormessage', 'ue-error'); }
    if (f === 'expression' && e.column) {
      const text = this.draft.expression;
      const at = e.column - 1;
      const len = Math.max(1, (e.token ?? '').length);
      this.where.replaceChildren(h('code', {}, text.slice(0, at), h('mark', { id: 'ue-token' }, text.slice(at, at + len) || ' '),
        text.slice(at + len)));
      this.where.hidden = false;
    }
  }

  fit() {
    if (!this.checked) return;
    this.fitBtn.disabled = true;
    this.state.textContent = `Fitting ${this.checked.id} on this session with the library …`;
    this.onFit(this.checked.toml, structuredClone(this.draft));
  }

  updateSave() {
    if (currentRole() === 'viewer') {   // roles.js keeps the button disabled and its tooltip
      this.saveBtn.disabled = true;
      this.saveWhy.textContent = 'Storing a rig version needs the operator token; a viewer can fit (the result is shown, not stored).';
      return;
    }
    const f = this.fittedHere();
    let why = '';
    if (!f) why = 'Fit the effect first: the version stores its fitted values.';
    else if (!this.checked) why = 'Waiting for the check of the effect.';
    this.saveBtn.disabled = Boolean(why);
    this.saveBtn.title = why;
    this.saveWhy.textContent = why;
  }

  /** Store the effect at its fitted values as an [effect.NAME] table of a new version of the rig. */
  async save() {
    const f = this.fittedHere();
    if (!f || !this.checked) return;
    clearError(this.err);
    this.saveBtn.disabled = true;
    const body = { ...this.body(), params: { ...this.body().params, ...f.params } };
    try {
      const checked = await this.api.post('/api/effects/check', body);
      if (!checked.valid) throw new Error(checked.errors[0].message);
      const note = `user effect ${f.effect} fitted on session ${this.sid.slice(0, 8)}`;
      const url = `/api/rig-versions/${encodeURIComponent(this.rig)}`;
      let v;
      try {
        v = await this.api.post(url, { effects: checked.toml, note });
      } catch (e) {
        if (e.status !== 404) throw e;       // a rig this server does not load: the version the session ran with
        v = await this.api.post(url, { effects: checked.toml, note, session_id: this.sid });
      }
      this.saved.textContent = `Saved as version ${v.digest} of ${this.rig}: every later analysis of this rig starts from ${f.effect}.`;
      this.saved.dataset.digest = v.digest;
    } catch (e) {
      showError(this.err, e);
    } finally {
      this.updateSave();
    }
  }

  destroy() {
    this.closed = true;
    clearTimeout(this.timer);
    this.el.remove();
  }
}

/** The first user effect an analysis fitted, as a draft (a stored result opens with it). @returns {Draft|null} */
function fromResult(r) {
  const [name, t] = Object.entries(r.user_effects?.tables ?? {})[0] ?? [];
  if (!t) return null;
  return { name, physics: t.physics ?? '', enters: t.enters, expression: t.expression,
    params: Object.keys(t.params).map((k) => ({ name: k, value: String(t.params[k]), lo: String(t.bounds[k][0]), hi: String(t.bounds[k][1]) })) };
}

function lastFit(r) { return r.ladder?.length ? r.ladder[r.ladder.length - 1].fit_percent : null; }
