// Characterise page (issue 9): guided identification experiments on the selected rig (sim or
// CAN), each recorded as a session and identified by the server (POST /api/identify/sessions/{id}):
// free vibration, a sweep or PRBS (the open-loop controller's torque programme), a
// slow ramp in both directions. Shows the spectrum, the Bode plot with coherence, the mode
// shapes against the model and the thesis's 25-trial tables, and the proposed rig-file diff
// with "accept" into a new rig version. docs/dashboard.md, "Characterise".

import { h, showError, clearError, progressBar, bytes } from '../components/feedback.js';
import { identifySession, rigVersions, thesisShapes } from '../api.js';
import { IdResult } from '../components/idresults.js';
import { RigFilePanel } from '../components/rigdiff.js';
import { ThesisShapes } from '../components/thesis.js';
import { term } from '../components/glossary.js';
import { EXPERIMENTS, runProcedure } from '../components/procedures.js';

export const title = 'Characterise';

/** @param {HTMLElement} root @param {import('../app.js').AppContext} ctx */
export function mount(root, ctx, params, query) {
  const page = new CharacterisePage(root, ctx, query);
  page.init();
  window.armlab.characterise = page;
  return { unmount: () => { page.destroy(); if (window.armlab.characterise === page) delete window.armlab.characterise; } };
}

class CharacterisePage {
  constructor(root, ctx, query) {
    this.ctx = ctx;
    this.api = ctx.api;
    this.rigs = [];
    this.kind = EXPERIMENTS[query.get('experiment')] ? query.get('experiment') : 'free';
    this.run = null;          // the procedure in progress: {abort(), experiment}
    this.result = null;       // the IdResult shown
    this.lastResult = null;   // its JSON (tests read it)
    this.thesis = null;

    // the rig and how to reach it
    this.rigSel = h('select', { id: 'cz-rig', name: 'rig' });
    this.driverSel = h('select', { id: 'cz-driver', name: 'driver' });
    this.seed = h('input', { id: 'cz-seed', name: 'seed', type: 'number', value: 1, step: 1, inputmode: 'numeric' });
    this.noise = h('input', { id: 'cz-noise', name: 'noise', type: 'checkbox', checked: true });
    this.effects = h('input', { id: 'cz-effects', name: 'effects', type: 'text', value: 'modal_damping:ratio=0.01',
      'aria-describedby': 'cz-effects-help' });
    this.simOpts = h('fieldset', { class: 'sim-opts' }, h('legend', {}, 'Simulator'),
      h('div', { class: 'row' }, h('label', { for: 'cz-seed' }, 'Seed'), this.seed, this.noise, h('label', { for: 'cz-noise' }, 'sensor noise')),
      h('label', { for: 'cz-effects' }, 'Effects (comma-separated)'), this.effects,
      h('p', { id: 'cz-effects-help', class: 'help' }, 'The simulated beam has no damping of its own: modal damping makes a free vibration decay as a real one does. '
        + 'Add e.g. tip_payload:mass=0.03 to see a correction proposed.'));
    this.rigInfo = h('p', { class: 'muted', id: 'cz-rig-info', 'aria-live': 'polite' });
    this.rigErr = h('p', { class: 'error-text', role: 'alert' });

    // 1: the experiment
    this.kindBox = h('div', { class: 'row cz-kinds', role: 'radiogroup', 'aria-label': 'identification experiment' },
      ...Object.entries(EXPERIMENTS).flatMap(([k, e]) => [
        h('input', { type: 'radio', name: 'cz-kind', id: `cz-kind-${k}`, value: k, checked: k === this.kind }),
        h('label', { for: `cz-kind-${k}`, class: 'seg' }, e.title)]));
    this.kindBox.addEventListener('change', (e) => { this.kind = e.target.value; this.renderCard(); });
    this.card = h('div', { class: 'cz-card', id: 'cz-card' });
    this.runErr = h('p', { id: 'cz-run-error', class: 'error-text', role: 'alert' });
    this.runState = h('p', { id: 'cz-run-state', class: 'state', role: 'status', 'aria-live': 'polite' });
    this.runBars = h('div', { class: 'cz-bars' });

    // import a measurement for any method
    this.csv = h('input', { id: 'cz-csv', name: 'measurement', type: 'file', accept: '.csv,text/csv' });
    this.rigToml = h('input', { id: 'cz-rigfile', name: 'rig', type: 'file', accept: '.toml' });
    this.impErr = h('p', { id: 'cz-import-error', class: 'error-text', role: 'alert' });
    this.impBars = h('div');
    this.importForm = h('form', { class: 'import', id: 'cz-import', novalidate: true, 'aria-labelledby': 'cz-imp-h' },
      h('h3', { id: 'cz-imp-h' }, 'Or import a measurement'),
      h('p', { class: 'help' }, 'A record from the rig\'s own DAQ, another lab or plant.simulate, in the spec\'s CSV format; with its rig file, '
        + 'or the rig chosen above. It becomes a session and is identified with the settings below.'),
      h('div', { class: 'grid2' }, h('label', { for: 'cz-csv' }, 'Measurement (CSV)'), this.csv,
        h('label', { for: 'cz-rigfile' }, 'Rig file (TOML, optional)'), this.rigToml),
      h('div', { class: 'row' }, h('button', { type: 'submit', id: 'cz-import-btn', 'data-operator': true }, 'Import and identify')),
      this.impBars, this.impErr);
    this.importForm.addEventListener('submit', (e) => { e.preventDefault(); this.importAndIdentify(); });

    // 2: identify a session
    this.sessionSel = h('select', { id: 'cz-session', name: 'session' });
    this.method = h('select', { id: 'cz-method', name: 'method' }, ...['auto', 'free', 'sweep', 'ramp'].map((m) => h('option', { value: m }, m)));
    this.hub = h('select', { id: 'cz-hub', name: 'hub' }, ...['auto', 'free', 'locked'].map((m) => h('option', { value: m }, m)));
    this.structure = h('select', { id: 'cz-structure', name: 'structure' }, ...['auto', 'motor', 'arm'].map((m) => h('option', { value: m }, m)));
    this.t0 = h('input', { id: 'cz-t0', name: 't0', type: 'number', step: 'any', placeholder: 'start', 'aria-describedby': 'cz-id-error' });
    this.t1 = h('input', { id: 'cz-t1', name: 't1', type: 'number', step: 'any', placeholder: 'end', 'aria-describedby': 'cz-id-error' });
    this.idBtn = h('button', { type: 'submit', id: 'cz-identify', class: 'primary' }, 'Identify');
    this.idErr = h('p', { id: 'cz-id-error', class: 'error-text', role: 'alert' });
    this.idBars = h('div');
    this.idForm = h('form', { id: 'cz-id-form', novalidate: true, 'aria-labelledby': 'cz-id-h' },
      h('div', { class: 'grid2' },
        h('label', { for: 'cz-session' }, 'Session'), h('div', { class: 'row' }, this.sessionSel,
          h('button', { type: 'button', id: 'cz-sessions-reload', onclick: () => this.loadSessions() }, 'Reload')),
        h('label', { for: 'cz-method' }, 'Method'), this.method,
        h('label', { for: 'cz-hub' }, 'Hub (free vibration)'), this.hub,
        h('label', { for: 'cz-structure' }, 'Structure (sweep)'), this.structure,
        h('label', { for: 'cz-t0' }, 'Analyse from … to'), h('div', { class: 'row' }, this.t0, this.t1, h('span', { class: 'unit' }, 's, session clock; empty: all'))),
      h('p', { class: 'help' }, 'auto picks the method from what the record holds and says why; the server names any choice it refuses.'),
      h('div', { class: 'row' }, this.idBtn), this.idBars, this.idErr);
    this.idForm.addEventListener('submit', (e) => { e.preventDefault(); this.identify(); });

    this.resultsBox = h('div', { id: 'cz-results' }, h('p', { class: 'muted' }, 'Run, import or choose a session, then identify it.'));
    this.rigBox = h('div');
    this.thesisBox = h('div', { id: 'cz-thesis' });
    this.thesisErr = h('p', { class: 'error-text', role: 'alert' });

    root.append(h('div', { class: 'characterise' },
      h('section', { class: 'panel', 'aria-labelledby': 'cz-h' },
        h('h2', { id: 'cz-h' }, 'Characterise the rig'),
        h('p', { class: 'help' }, 'Identify natural frequencies, damping, mode shapes, the drive\'s response, inertia and friction from experiments, '
          + 'compare them with the rig file\'s model and accept the corrections it proposes into a new rig version.'),
        h('div', { class: 'grid2 cz-rig' }, h('label', { for: 'cz-rig' }, 'Rig'), this.rigSel, h('label', { for: 'cz-driver' }, 'Driver'), this.driverSel),
        this.simOpts, this.rigInfo, this.rigErr),
      h('section', { class: 'panel', 'aria-labelledby': 'cz-exp-h' },
        h('h2', { id: 'cz-exp-h' }, '1 · The experiment'), this.kindBox, this.card, this.runState, this.runBars, this.runErr,
        this.importForm),
      h('section', { class: 'panel', 'aria-labelledby': 'cz-id-h' }, h('h2', { id: 'cz-id-h' }, '2 · Identify'), this.idForm),
      h('section', { class: 'panel', 'aria-labelledby': 'cz-res-h' }, h('h2', { id: 'cz-res-h' }, '3 · Results'), this.resultsBox),
      h('section', { class: 'panel', 'aria-labelledby': 'cz-rigfile-h' }, h('h2', { id: 'cz-rigfile-h' }, '4 · The rig file'), this.rigBox),
      h('section', { class: 'panel', 'aria-labelledby': 'cz-thesis-h' }, h('h2', { id: 'cz-thesis-h' }, 'The thesis\'s measured mode shapes (25 trials)'),
        h('p', { class: 'help' }, 'Measured in the thesis (', term('seed001', 'seed 001'), ', appendix B): each mode\'s deflection at three points, 25 trials, normalised to point 3; the mean and spread per point '
          + 'beside the thesis\'s theory and this rig\'s model at the same ξ = x/L. These are the thesis\'s arms, not the one on the bench.'),
        this.thesisBox, this.thesisErr)));
    this.rigPanel = new RigFilePanel(this.rigBox, ctx);
    this.rigPanel.onAccepted = () => this.loadRigInfo(this.rig);

    this.rigSel.addEventListener('change', () => this.rigChanged());
    this.driverSel.addEventListener('change', () => { this.simOpts.hidden = this.driverSel.value !== 'sim'; this.renderCard(); });
    this._onEstop = () => this.run?.abort('E-stop');
    document.addEventListener('armlab:estop', this._onEstop);
    this.renderCard();
  }

  async init() {
    try {
      const [rigs, drivers] = await Promise.all([this.ctx.rigs(), this.api.get('/api/drivers')]);
      this.rigs = rigs;
      this.rigSel.replaceChildren(...rigs.map((r) => h('option', { value: r.name, disabled: r.kind !== 'flexible_arm' },
        r.kind === 'flexible_arm' ? r.name : `${r.name} (SCARA: identification needs a flexible arm)`)));
      const arm = rigs.find((r) => r.kind === 'flexible_arm');
      if (arm) this.rigSel.value = arm.name;
      this.driverSel.replaceChildren(...drivers.map((d) => h('option', { value: d.name, title: d.summary }, d.name)));
      this.driverSel.value = drivers.some((d) => d.name === 'sim') ? 'sim' : drivers[0]?.name;
      this.simOpts.hidden = this.driverSel.value !== 'sim';
      this.renderCard();
      await Promise.all([this.rigChanged(), this.loadSessions()]);
    } catch (e) { showError(this.rigErr, e); }
  }

  get rig() { return this.rigs.find((r) => r.name === this.rigSel.value); }

  async rigChanged() {
    const rig = this.rig;
    if (!rig) return;
    clearError(this.rigErr);
    await Promise.all([this.loadThesis(rig.name), this.loadRigInfo(rig)]);
    if (!this.lastResult) await this.rigPanel.loadVersions(rig.name);
  }

  /** Which version of the rig file new experiments run on. */
  async loadRigInfo(rig) {
    if (!rig) return;
    try {
      const v = await rigVersions(this.api, rig.name);
      this.rigInfo.textContent = v.current
        ? `New experiments on ${rig.name} run on its accepted version ${v.current} (${v.versions.length} stored versions).`
        : `${rig.name} (${rig.source ?? 'rig file'}): no accepted versions; experiments run on the rig file as loaded.`;
    } catch (e) { showError(this.rigErr, e); }
  }

  async loadThesis(rig) {
    clearError(this.thesisErr);
    try {
      const tables = await thesisShapes(this.api, rig);
      this.thesis?.destroy();
      this.thesis = new ThesisShapes(this.thesisBox, tables);
    } catch (e) { showError(this.thesisErr, e); }
  }

  renderCard() {
    const e = EXPERIMENTS[this.kind];
    const driver = this.driverSel.value || 'sim';
    this.card.replaceChildren(e.card({ driver, running: !!this.run, start: (values, form) => this.startRun(values, form),
      stop: () => this.run?.abort('stopped by you') }));
    this.card.dataset.kind = this.kind;
  }

  /** Run the chosen procedure on the rig, then identify the session it recorded. */
  async startRun(values, form) {
    clearError(this.runErr, form);
    this.seed.removeAttribute('aria-invalid');
    this.effects.removeAttribute('aria-invalid');
    if (this.run) return;
    const rig = this.rig;
    if (!rig) { showError(this.runErr, new Error('choose a flexible-arm rig first')); return; }
    const body = { rig: rig.name, driver: this.driverSel.value };
    if (body.driver === 'sim') {
      const opts = { noise: this.noise.checked };
      if (this.seed.value !== '') opts.seed = Number(this.seed.value);
      const fx = this.effects.value.split(',').map((s) => s.trim()).filter(Boolean);
      if (fx.length) opts.effects = fx;
      body.driver_options = opts;
    }
    const bar = progressBar(this.runBars, 'experiment');
    bar.set(null, 'starting the experiment …');
    const setState = (text) => { this.runState.textContent = text; };
    this.run = runProcedure(this.api, this.kind, body, values, {
      progress: (fraction, text) => { bar.set(fraction, text); setState(text); },
    });
    this.setRunning(true);
    this.ctx.refreshStatus();
    try {
      const { sessionId, identify } = await this.run.done;
      bar.done(`recorded as session ${sessionId.slice(0, 8)}`);
      setState(`Recorded as session ${sessionId.slice(0, 8)}; identifying …`);
      await this.loadSessions(sessionId);
      this.setIdentifyOptions(identify);
      await this.identify();
      setState(`Session ${sessionId.slice(0, 8)} recorded and identified.`);
    } catch (e) {
      bar.fail();
      setState(e.name === 'AbortError' ? `Stopped: ${e.message}.` : 'The experiment did not complete.');
      if (e.name !== 'AbortError') showError(this.runErr, e, form);
      // the simulator's options sit above the card: the server names them driver_options.… or "effect …"
      if (e.field === 'seed') this.seed.setAttribute('aria-invalid', 'true');
      if (e.field === 'effects' || /^effect /.test(e.message)) this.effects.setAttribute('aria-invalid', 'true');
    } finally {
      this.run = null;
      this.setRunning(false);
      this.ctx.refreshStatus();
    }
  }

  /** The card's Run and Stop buttons (the card keeps the values typed into it). */
  setRunning(running) {
    const run = this.card.querySelector('#cz-run');
    const stop = this.card.querySelector('#cz-stop');
    if (run) run.disabled = running;
    if (stop) stop.disabled = !running;
    for (const r of this.kindBox.querySelectorAll('input')) r.disabled = running;
    this.driverSel.disabled = running;
    this.rigSel.disabled = running;
  }

  setIdentifyOptions(opts) {
    this.method.value = opts.method ?? 'auto';
    this.hub.value = opts.hub ?? 'auto';
    this.structure.value = opts.structure ?? 'auto';
    this.t0.value = '';
    this.t1.value = '';
  }

  async importAndIdentify() {
    clearError(this.impErr, this.importForm);
    const csv = this.csv.files[0];
    if (!csv) { showError(this.impErr, new Error('choose the measurement CSV file')); this.csv.setAttribute('aria-invalid', 'true'); return; }
    const form = new FormData();
    form.append('measurement', csv);
    if (this.rigToml.files[0]) form.append('rig', this.rigToml.files[0]);
    else if (this.rig) form.append('rig_name', this.rig.name);
    const bar = progressBar(this.impBars, `uploading ${csv.name}`);
    bar.set(0);
    try {
      const r = await this.api.upload('/api/sessions/import', form, {
        onProgress: (sent, total) => bar.set(total ? sent / total : null,
          sent >= total ? `checking ${csv.name} …` : `uploading ${csv.name}: ${bytes(sent)} of ${bytes(total)}`),
      });
      bar.done(`imported as session ${r.id.slice(0, 8)}`);
      await this.loadSessions(r.id);
      this.setIdentifyOptions(EXPERIMENTS[this.kind].identify);
      this.method.value = 'auto';    // an imported record: let the server say what it holds
      await this.identify();
    } catch (e) {
      bar.fail();
      showError(this.impErr, e, this.importForm);
    }
  }

  async loadSessions(select) {
    try {
      const r = await this.api.get('/api/sessions', { limit: 50 });
      const arm = r.items.filter((s) => (s.rig_kind ?? 'flexible_arm') === 'flexible_arm');
      const keep = select ?? this.sessionSel.value;
      this.sessionSel.replaceChildren(...(arm.length ? arm.map((s) => h('option', { value: s.id },
        `${s.id.slice(0, 8)} · ${s.rig} · ${s.kind}${s.controller ? ` (${s.controller})` : ''} · ${s.started_at ? new Date(s.started_at).toLocaleString() : ''}`
        + ` · ${s.duration != null ? `${s.duration.toFixed(1)} s` : ''}${s.end_reason == null ? ' · recording' : ''}`))
        : [h('option', { value: '' }, 'no sessions yet: run or import one')]));
      if (keep && arm.some((s) => s.id === keep)) this.sessionSel.value = keep;
    } catch (e) { showError(this.idErr, e); }
  }

  async identify() {
    clearError(this.idErr, this.idForm);
    const sid = this.sessionSel.value;
    if (!sid) { showError(this.idErr, new Error('choose a session (run or import one first)')); return; }
    const body = { method: this.method.value, hub: this.hub.value, structure: this.structure.value };
    if (this.t0.value !== '') body.t0 = Number(this.t0.value);
    if (this.t1.value !== '') body.t1 = Number(this.t1.value);
    const bar = progressBar(this.idBars, 'identifying');
    bar.set(null, `identifying session ${sid.slice(0, 8)}: the server fits the record …`);
    this.idBtn.disabled = true;
    try {
      const res = await identifySession(this.api, sid, body);
      bar.done(`identified: ${res.method}`);
      this.show(res);
    } catch (e) {
      bar.fail();
      showError(this.idErr, e, this.idForm);
    } finally {
      this.idBtn.disabled = false;
    }
  }

  /** @param {any} res an identification result */
  show(res) {
    this.lastResult = res;
    this.result?.destroy();
    this.resultsBox.replaceChildren();
    this.result = new IdResult(this.resultsBox, res);
    this.rigPanel.show(res);
  }

  destroy() {
    document.removeEventListener('armlab:estop', this._onEstop);
    this.run?.abort('left the page');
    this.result?.destroy();
    this.thesis?.destroy();
  }
}
