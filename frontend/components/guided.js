// Guided experiments: for a suspected effect, the run that exposes it best (a slow
// triangle for Coulomb friction, sharp steps with quiet rests for damping, short pulses
// for a delay …), started with one click, followed to its end, then analysed by the
// server; the page links to that analysis.

import { h, showError, clearError, progressBar } from './feedback.js';
import { guidedProgrammes, programmeStatus, startProgramme } from '../api.js';
import { describeParam, effectName } from './physics.js';

const EVERY_MS = 1000;

export class GuidedRunner {
  /**
   * @param {HTMLElement} parent where the settings and the progress go
   * @param {import('../app.js').AppContext} ctx
   * @param {string} rig the rig the programmes run on
   * @param {(effect: string) => Record<string, any> | null} [fitted] the analysis's fitted parameters of an effect:
   *        on the simulator the guided run carries the suspected effect at these values unless the user unticks it
   */
  constructor(parent, ctx, rig, fitted = () => null) {
    this.ctx = ctx;
    this.fitted = fitted;
    this.carry = new Map();        // effect → its "carry it" checkbox
    this.rig = rig;
    this.programmes = [];
    this.run = null;
    this.timer = null;
    this.buttons = [];
    this.driver = h('select', { id: 'guided-driver', name: 'driver' });
    this.scale = h('input', { id: 'guided-time-scale', name: 'time_scale', type: 'number', min: 0.1, max: 1, step: 0.05, value: 1,
      'aria-describedby': 'guided-time-scale-help' });
    this.effects = h('input', { id: 'guided-effects', name: 'effects', type: 'text', placeholder: 'e.g. modal_damping:ratio=0.015',
      'aria-describedby': 'guided-effects-help' });
    this.simBox = h('div', { class: 'grid2' }, h('label', { for: 'guided-effects' }, 'Simulator effects'), this.effects);
    this.settings = h('details', { class: 'guided-settings' },
      h('summary', {}, 'Settings of the guided runs'),
      h('div', { class: 'grid2' },
        h('label', { for: 'guided-driver' }, 'Driver'), this.driver,
        h('label', { for: 'guided-time-scale' }, 'Time scale'), this.scale),
      h('p', { id: 'guided-time-scale-help', class: 'help' }, '1: the programme as designed; 0.3: the same moves 3.3 times faster (a quick look).'),
      this.simBox,
      h('p', { id: 'guided-effects-help', class: 'help' }, 'With the simulator: physics added to the simulated rig (comma-separated), so the run has something to expose.'));
    this.status = h('div', { class: 'guided-status', id: 'guided-status', 'aria-live': 'polite' });
    this.el = h('section', { class: 'panel guided', 'aria-labelledby': 'guided-h' },
      h('h2', { id: 'guided-h' }, 'Guided experiments'),
      h('p', { class: 'help' }, 'Each suspect has a run that shows it best; start it from its card. When it ends the server analyses it.'),
      this.settings, this.status);
    parent.append(this.el);
    this.driver.addEventListener('change', () => { this.simBox.hidden = this.driver.value !== 'sim'; });
  }

  async init() {
    const [progs, drivers] = await Promise.all([guidedProgrammes(this.ctx.api, this.rig),
      this.ctx.api.get('/api/drivers').catch(() => [{ name: 'sim' }])]);
    this.programmes = progs;
    this.driver.replaceChildren(...drivers.map((d) => h('option', { value: d.name, title: d.summary ?? '' }, d.name)));
    this.driver.value = drivers.some((d) => d.name === 'sim') ? 'sim' : drivers[0]?.name;
    this.simBox.hidden = this.driver.value !== 'sim';
    return progs;
  }

  /** The programme whose effects include `effect`, if any. */
  forEffect(effect) { return this.programmes.find((p) => p.effects.includes(effect)) ?? null; }

  /**
   * A card's "run the experiment that exposes it" block: the button, why, and its error.
   * @param {string} effect
   */
  offer(effect) {
    const p = this.forEffect(effect);
    if (!p) return h('p', { class: 'help' }, 'No guided experiment for this effect.');
    const err = h('p', { class: 'error-text', role: 'alert' });
    const btn = h('button', { type: 'button', class: 'guided-start', 'data-operator': true, dataset: { effect, programme: p.id } },
      `▶ Run the experiment that exposes it: “${p.title}” (${Math.round(p.duration)} s)`);
    btn.addEventListener('click', () => this.start(effect, btn, err));
    this.buttons.push(btn);
    if (this.running()) btn.disabled = true;
    const spec = this.effectSpec(effect);
    let carryBox = null;
    if (spec) {
      const id = `guided-carry-${effect}`;
      const box = h('input', { type: 'checkbox', id, name: 'carry', checked: true, dataset: { effect } });
      this.carry.set(effect, box);
      carryBox = h('div', { class: 'check guided-carry' }, box, h('label', { for: id },
        `on the simulator, run it with ${effectName(effect).toLowerCase()} at the fitted value (${spec.words})`));
    }
    return h('div', { class: 'guided-offer' }, btn, carryBox, h('p', { class: 'help' }, p.why), err);
  }

  /**
   * The effect at its fitted value as the simulator's effect string ("hub_coulomb_friction:torque=0.0500…")
   * and in words; null when not fitted or a parameter is not a number.
   */
  effectSpec(effect) {
    const params = this.fitted(effect);
    if (!params || !Object.keys(params).length) return null;
    const entries = Object.entries(params);
    const ok = (v) => typeof v === 'number' && Number.isFinite(v);
    if (entries.some(([, v]) => !(ok(v) || (Array.isArray(v) && v.length && v.every(ok))))) return null;
    // lists as a;b;c (plant.effects.parse_effect); numbers at full precision
    return { text: `${effect}:${entries.map(([k, v]) => `${k}=${Array.isArray(v) ? v.join(';') : v}`).join(',')}`,
      words: entries.map(([k, v]) => describeParam(effect, k, v)).join(', ') };
  }

  running() { return !!this.run && ['running', 'analysing'].includes(this.run.state); }

  async start(effect, btn, err) {
    clearError(err);
    const body = { rig: this.rig, effect, driver: this.driver.value };
    const ts = Number(this.scale.value);
    if (this.scale.value !== '' && ts !== 1) body.time_scale = ts;
    this.carried = null;
    if (body.driver === 'sim') {
      // the field's effects are comma-separated; an effect's own parameters follow its colon
      const fx = splitEffects(this.effects.value);
      const spec = this.effectSpec(effect);
      const carry = this.carry.get(effect);
      if (spec && carry?.checked && !fx.some((f) => f.split(':')[0] === effect)) {
        fx.push(spec.text);
        this.carried = { on: true, words: spec.words };
      } else if (spec && carry && !carry.checked) this.carried = { on: false };
      body.driver_options = fx.length ? { effects: fx } : {};
    }
    for (const b of this.buttons) b.disabled = true;
    try {
      const run = await startProgramme(this.ctx.api, body);
      this.follow(run, effect);
      this.ctx.refreshStatus();
    } catch (e) {
      showError(err, e, this.settings);
      if (e.field === 'time_scale') this.settings.open = true;
      for (const b of this.buttons) b.disabled = false;
    }
  }

  /** Follow a started programme until it is analysed. */
  follow(run, effect) {
    clearInterval(this.timer);
    this.run = run;
    this.status.replaceChildren();
    this.statusText = h('p', { class: 'state', id: 'guided-state', role: 'status' });
    this.links = h('p', { class: 'row' });
    this.err = h('p', { class: 'error-text', role: 'alert' });
    this.bar = progressBar(this.status, `“${run.programme.title}”`);
    this.bar.el.id = 'guided-progress';
    const carried = this.carried == null ? null : h('p', { class: 'help', id: 'guided-carried', dataset: { carried: String(this.carried.on) } },
      this.carried.on ? `The simulator carries the suspected effect at its fitted value: ${this.carried.words}.`
        : 'The simulator runs without the suspected effect (you unticked it): the analysis should find nothing of it.');
    this.status.append(h('h3', {}, `Running “${run.programme.title}” for ${effectName(effect)}`), carried, this.statusText, this.links, this.err);
    this.links.append(h('a', { class: 'button', href: '#/live' }, 'Watch it on the live page'));
    this.render(run);
    this.timer = setInterval(() => this.poll(), EVERY_MS);
  }

  async poll() {
    if (!this.run) return;
    try {
      const r = await programmeStatus(this.ctx.api, this.run.experiment);
      this.run = { ...this.run, ...r };
      this.render(this.run);
    } catch (e) { showError(this.err, e); clearInterval(this.timer); }
  }

  render(r) {
    const nSteps = r.programme.steps.length;
    this.status.dataset.state = r.state;
    this.statusText.dataset.state = r.state;
    if (r.state === 'running') {
      this.bar.set(r.progress, `running: ${r.steps_sent} of ${nSteps} moves sent, ${Math.round(100 * r.progress)} %`);
      this.statusText.textContent = `Running on ${this.rig}: experiment ${r.experiment}${r.session ? `, recorded as session ${r.session.slice(0, 8)}` : ''}.`;
    } else if (r.state === 'analysing') {
      const a = r.analysis;
      this.bar.set(a ? a.progress : null, a ? `analysing: ${a.message} (${Math.round(100 * a.progress)} %)` : 'analysing …');
      this.statusText.textContent = 'The run has ended; the server is analysing it.';
    } else {
      clearInterval(this.timer);
      for (const b of this.buttons) b.disabled = false;
      if (r.state === 'done') {
        this.bar.set(1, 'done');
        this.statusText.textContent = 'Done: the run is recorded and analysed.';
      } else {
        this.bar.set(null, r.state);
        this.statusText.textContent = `The guided run ${r.state}${r.error ? `: ${r.error}` : ''}${r.analysis?.error ? `: ${r.analysis.error}` : ''}.`;
      }
    }
    if (r.analysis_job && r.session && !this.links.querySelector('.guided-analysis')) {
      this.links.append(h('a', { class: 'button guided-analysis', href: `#/analysis/${r.session}?job=${r.analysis_job}` },
        `Open the analysis of session ${r.session.slice(0, 8)}`));
    }
  }

  destroy() { clearInterval(this.timer); this.el.remove(); }
}

/** "a:x=1,y=2, b:z=3" → ["a:x=1,y=2", "b:z=3"]: a comma starts a new effect only before an id with a colon or none. */
function splitEffects(text) {
  const out = [];
  for (const part of text.split(',').map((x) => x.trim()).filter(Boolean)) {
    if (out.length && /^[^:=]+=/.test(part) && out[out.length - 1].includes(':')) out[out.length - 1] += `,${part}`;
    else out.push(part);
  }
  return out;
}
