// The guided identification experiments of the characterise page: what each needs, what the
// server can drive for it, and the run itself through the ordinary experiment routes
// (POST /api/experiments, PUT …/setpoint, PUT …/gains, POST …/stop; docs/server.md).
//
// Every experiment the server runs goes through a controller:
//   free vibration — a PD step, then the release: the PD gains set to zero (forced past the
//     stability check), so the motor gives no torque and the hub turns freely while the beam
//     rings down (or, with the hub locked by a brake, zero torque while you tap the beam);
//   sweep / PRBS   — the open-loop controller plays a PRBS or chirp on the torque, with only a weak
//     centring spring fed back (low-passed out of the sweep's band, so H₁ stays unbiased);
//   ramp           — slow back-and-forth moves under the LQR controller: the smooth, slow torque
//     it applies is fitted like a ramp's (J_T θ̈ = τ − friction needs only τ and θ).

import { h } from './feedback.js';

const REST_S = 0.5;          // at rest before the excitation: the record starts still
const ZERO_PD = { gains: { kp: 0, kd: 0, ki: 0 }, force: true };

/**
 * @typedef {object} CardOptions
 * @property {string} driver
 * @property {boolean} running
 * @property {(values: Record<string, any>, form: HTMLFormElement) => void} start
 * @property {() => void} stop
 */

function needs(items) {
  return h('dl', { class: 'needs' }, ...items.flatMap(([k, v]) => [h('dt', {}, k), h('dd', {}, v)]));
}

/** One row of the card's grid (label, input, unit and help); a `display: contents` box, so it can be hidden. */
function numberField(name, label, value, unit, help, attrs = {}) {
  const id = `cz-${name}`;
  return h('div', { class: 'field-row' }, h('label', { for: id }, label),
    h('input', { id, name, type: 'number', step: 'any', value, required: true, 'aria-describedby': `${id}-unit cz-run-error`, ...attrs }),
    h('span', { class: 'unit', id: `${id}-unit` }, `${unit}${help ? ` · ${help}` : ''}`));
}

function runForm(o, fields, label, extra = []) {
  const form = h('form', { class: 'cz-run', novalidate: true },
    ...extra, h('div', { class: 'grid3' }, ...fields),
    h('div', { class: 'row' },
      h('button', { type: 'submit', id: 'cz-run', class: 'primary', disabled: o.running, 'data-operator': true }, label),
      h('button', { type: 'button', id: 'cz-stop', disabled: !o.running, onclick: () => o.stop(), 'data-operator': true }, 'Stop')));
  form.addEventListener('submit', (e) => {
    e.preventDefault();
    const values = {};
    for (const el of form.querySelectorAll('input:not(:disabled)')) {
      if (el.type === 'radio') { if (el.checked) values[el.name] = el.value; } else values[el.name] = el.value === '' ? null : Number(el.value);
    }
    o.start(values, form);
  });
  return form;
}

export const EXPERIMENTS = {
  free: {
    title: 'Free vibration',
    identify: { method: 'free', hub: 'auto' },
    /** @param {CardOptions} o */
    card(o) {
      const release = h('input', { type: 'radio', name: 'excitation', id: 'cz-exc-release', value: 'release', checked: true });
      const tap = h('input', { type: 'radio', name: 'excitation', id: 'cz-exc-tap', value: 'tap' });
      const stepFields = [numberField('theta', 'Step to θ', 0.3, 'rad', 'the hub angle the PD moves to'),
        numberField('release_s', 'Release after', 0.7, 's', 'near the overshoot peak, where the hub is nearly still')];
      const form = runForm(o, [...stepFields, numberField('record_s', 'Record', 6, 's', 'with zero torque, the beam ringing down')],
        'Run free vibration', [h('div', { class: 'row', role: 'radiogroup', 'aria-label': 'excitation' },
          release, h('label', { for: 'cz-exc-release' }, 'release after a step (hub free)'),
          tap, h('label', { for: 'cz-exc-tap' }, 'tap the beam (hub locked by a brake)'))]);
      const sync = () => {
        for (const f of stepFields) {
          f.hidden = tap.checked;
          f.querySelector('input').disabled = tap.checked;   // not sent, not reached by Tab
        }
      };
      release.addEventListener('change', sync);
      tap.addEventListener('change', sync);
      return h('div', {},
        needs([
          ['gives', 'natural frequencies (fit, peak, half-power), damping ratios (three ways), mode shapes at the gauges against the model'],
          ['hub', 'free (it turns freely after the release) or locked by a brake for a tap; the model\'s frequencies differ: hub free 9.42 / 25.15 Hz, locked 2.08 / 15.21 Hz on the default rig (the continuum\'s exact values; `armlab modes` prints the model\'s beside them)'],
          ['loop', 'open: zero torque while the record is analysed'],
          ['channels', 'the strain gauges ε₁…ε₃ (θ̇ tells a free hub from a locked one)'],
          ['the server drives', 'PD controller, 0.5 s at rest, a step to θ, then the release: the PD gains set to zero '
            + '(forced past the stability check), so the motor gives no torque; then it stops and identifies the session'],
        ]),
        h('p', { class: 'warning' }, o.driver === 'sim'
          ? 'After the release the simulated hub coasts at whatever rate it had; if it reaches its soft limit the run stops there and the record is still used. '
            + 'Nobody taps the simulated beam: use the release.'
          : 'After the release nothing holds the hub: it coasts until friction stops it. Make sure the arm may turn freely; the E-stop (Esc) stays available. '
            + 'For a tap, lock the hub with a brake and tap the beam once the recording starts.'),
        form);
    },
  },
  sweep: {
    title: 'Sweep / PRBS',
    identify: { method: 'sweep', structure: 'auto' },
    /** @param {CardOptions} o */
    card(o) {
      const prbs = h('input', { type: 'radio', name: 'signal', id: 'cz-sig-prbs', value: 'prbs', checked: true });
      const chirp = h('input', { type: 'radio', name: 'signal', id: 'cz-sig-chirp', value: 'chirp' });
      const prbsFields = [numberField('hold', 'Bit time', 0.002, 's', 'PRBS: the torque holds ±amplitude this long; short bits reach high frequencies')];
      const chirpFields = [numberField('f0', 'From', 0.5, 'Hz', 'chirp: start frequency'),
        numberField('f1', 'To', 40, 'Hz', 'chirp: end frequency (≤ half the sample rate)')];
      const form = runForm(o, [numberField('amplitude', 'Amplitude', 0.25, 'N m', 'of the torque programme'),
        numberField('duration', 'Duration', 20, 's', 'longer: more averages, a smoother FRF'),
        ...prbsFields, ...chirpFields,
        numberField('centre_bandwidth', 'Centring spring', 0.5, 'rad/s', 'a weak, low-passed PD that keeps the hub near θ = 0; 0: none (the hub drifts)')],
      'Run sweep', [h('div', { class: 'row', role: 'radiogroup', 'aria-label': 'torque programme' },
        prbs, h('label', { for: 'cz-sig-prbs' }, 'PRBS'), chirp, h('label', { for: 'cz-sig-chirp' }, 'chirp (swept sine)'))]);
      const sync = () => {
        for (const [fields, off] of [[prbsFields, !prbs.checked], [chirpFields, !chirp.checked]]) {
          for (const f of fields) { f.hidden = off; f.querySelector('input').disabled = off; }
        }
      };
      prbs.addEventListener('change', sync);
      chirp.addEventListener('change', sync);
      sync();
      return h('div', {},
        needs([
          ['gives', 'the frequency response torque → θ̇ and → each strain with coherence; a fitted transfer function (arm: J_T, hub-free poles, hub-locked zeros; motor: amplifier pole, two motor poles, the armature–tachometer resonance), its poles, zeros and fit'],
          ['hub', 'free (the arm), or the motor alone on the bench'],
          ['loop', 'open: a PRBS or chirp on the torque command; only a weak centring spring, low-passed out of the sweep\'s band, is fed back'],
          ['channels', 'torque, θ̇ (and θ for the encoder\'s rate); strains optional'],
          ['the server drives', 'the open-loop controller: the torque programme from the first cycle, then rest; then it stops and identifies the session as a sweep'],
        ]),
        h('p', { class: 'warning', id: 'cz-sweep-note' }, o.driver === 'sim'
          ? 'The simulated hub turns freely; the centring spring (ω = 0.5 rad/s, well below the sweep) keeps it within a few tenths of a radian. '
            + 'On the default rig PRBS ±0.25 N m with a 2 ms bit for 20 s gives the hub-free frequencies within 0.5 %.'
          : 'Nothing but the weak centring spring holds the hub while the torque programme plays: make sure the arm may turn freely; the soft limits '
            + 'stop the run and the E-stop (Esc) stays available. Start with a small amplitude.'),
        form);
    },
  },
  ramp: {
    title: 'Slow ramp',
    identify: { method: 'ramp' },
    /** @param {CardOptions} o */
    card(o) {
      return h('div', {},
        needs([
          ['gives', 'total inertia J_T, Coulomb and viscous friction and a torque offset by least squares, with 95 % intervals; friction against speed'],
          ['hub', 'free, sliding in both directions for ≥ 2 s each'],
          ['loop', 'ideally open (slow torque triangles, positive then negative); here closed, see below'],
          ['channels', 'torque and θ'],
          ['the server drives', 'LQR controller, 0.5 s at rest, then slow moves to +θ, −θ, +θ and back to 0 (one, two, two and one leg times); then it stops and identifies the session as a ramp'],
        ]),
        h('p', { class: 'warning' }, 'The server drives this ramp in closed loop, a substitute for the thesis\'s open-loop torque ramp: the fit sees the controller\'s smooth, '
          + 'slow torque, which needs only τ and θ to fit J_T θ̈ = τ − T_c sgn θ̇ − b θ̇ − τ₀. On the simulator with 0.05 N m Coulomb friction it gave '
          + 'J_T within 0.5 % and the Coulomb friction within 1 %. An open-loop ramp recorded elsewhere can be imported below.'),
        runForm(o, [numberField('theta', 'Amplitude θ', 0.8, 'rad', 'the moves go to ±θ'),
          numberField('duration', 'Leg time', 4, 's', 'the run takes 6 × this + 0.5 s')], 'Run slow ramp'));
    },
  },
};

function abortError(reason) {
  const e = new Error(reason || 'stopped');
  e.name = 'AbortError';
  return e;
}

/**
 * Run one procedure; resolves `done` to the recorded session and the identify options to use.
 * @param {import('../api.js').Api} api
 * @param {string} kind 'free' | 'sweep' | 'ramp'
 * @param {{rig: string, driver: string, driver_options?: object}} body
 * @param {Record<string, any>} v the card form's values
 * @param {{progress: (fraction: number|null, text: string) => void}} on
 */
export function runProcedure(api, kind, body, v, on) {
  const ac = new AbortController();
  const signal = ac.signal;
  let exp = null;
  let reason = '';
  let stopped = false;
  const stop = async () => {
    if (!exp || stopped) return;
    stopped = true;
    await api.post(`/api/experiments/${exp.id}/stop`).catch(() => {});
  };
  const sleep = (ms) => new Promise((resolve, reject) => {
    if (signal.aborted) { reject(abortError(reason)); return; }
    const t = setTimeout(resolve, ms);
    signal.addEventListener('abort', () => { clearTimeout(t); reject(abortError(reason)); }, { once: true });
  });
  const check = () => { if (signal.aborted) throw abortError(reason); };
  const t0 = performance.now();
  let total = 1;
  const elapsed = () => (performance.now() - t0) / 1000;
  /** wait `s` seconds, saying `text` with the overall progress; watch the experiment while recording */
  const hold = async (s, text, watch = false) => {
    const end = performance.now() + s * 1000;
    let lastPoll = performance.now();
    while (performance.now() < end) {
      const left = (end - performance.now()) / 1000;
      on.progress(Math.min(0.99, elapsed() / total), `${text} (${left.toFixed(1)} s left)`);
      await sleep(Math.min(100, Math.max(0, end - performance.now())));
      if (watch && performance.now() - lastPoll > 500) {
        lastPoll = performance.now();
        const e = await api.get(`/api/experiments/${exp.id}`);
        if (e.state !== 'running') return e;
      }
    }
    return null;
  };

  const done = (async () => {
    try {
      const controller = { ramp: 'lqr', sweep: 'open-loop' }[kind] ?? 'pd';
      let identify;
      if (kind === 'free') {
        const tap = v.excitation === 'tap';
        total = REST_S + (tap ? 0 : v.release_s ?? 0) + (v.record_s ?? 0) + 1;
        identify = { method: 'free', hub: tap ? 'locked' : 'auto' };
      } else if (kind === 'ramp') {
        total = REST_S + 6 * (v.duration ?? 0) + 1.5;
        identify = EXPERIMENTS.ramp.identify;
      } else if (kind === 'sweep') {
        total = (v.duration ?? 0) + 1.5;
        identify = EXPERIMENTS.sweep.identify;
      } else {
        throw new Error(`unknown experiment ${kind}`);
      }
      on.progress(null, `starting ${controller} on ${body.rig} (${body.driver}) …`);
      // a sweep's card fields are the open-loop controller's gains (the server checks and names each one)
      exp = await api.post('/api/experiments', kind === 'sweep' ? { ...body, controller, gains: v } : { ...body, controller });
      if (!exp.session_id) {
        await stop();
        throw new Error('this server does not record sessions (ARMLAB_RECORD_SESSIONS=false): nothing to identify');
      }
      check();
      const sp = (body2) => api.put(`/api/experiments/${exp.id}/setpoint`, body2);
      let ended = null;
      if (kind === 'free') {
        await hold(REST_S, 'at rest');
        if (v.excitation === 'tap') {
          await api.put(`/api/experiments/${exp.id}/gains`, ZERO_PD);
          ended = await hold(v.record_s, 'zero torque: tap the beam now; recording', true);
        } else {
          await sp({ theta: v.theta, duration: 0 });
          await hold(v.release_s, `step to θ = ${v.theta} rad`);
          await api.put(`/api/experiments/${exp.id}/gains`, ZERO_PD);
          ended = await hold(v.record_s, 'released (zero torque): recording the free vibration', true);
        }
      } else if (kind === 'sweep') {
        ended = await hold(v.duration + 0.5, `${v.signal === 'chirp' ? `chirp ${v.f0}–${v.f1} Hz` : 'PRBS'} ±${v.amplitude} N m on the torque; recording`, true);
      } else {
        await hold(REST_S, 'at rest');
        const T = v.duration;
        for (const [theta, k] of [[v.theta, 1], [-v.theta, 2], [v.theta, 2], [0, 1]]) {
          await sp({ theta, duration: k * T });
          ended = await hold(k * T + 0.2, `slow move to θ = ${theta} rad over ${k * T} s`, true);
          if (ended) break;
        }
      }
      if (ended && ended.end_reason !== 'limit') {
        stopped = true;
        throw new Error(`the experiment ended early: ${ended.end_reason}${ended.end_detail ? `: ${ended.end_detail}` : ''}`);
      }
      on.progress(0.99, ended ? `the hub reached its soft limit (${ended.end_detail}); using the record so far`
        : 'stopping; waiting for the recording to close …');
      await stop();
      const sid = exp.session_id;
      for (let i = 0; ; i++) {             // the recorder writes its last chunk in its own thread
        const s = await api.get(`/api/sessions/${sid}`);
        if (s.end_reason != null) break;
        if (i > 150) throw new Error(`session ${sid.slice(0, 8)} was not closed within 15 s`);
        await sleep(100);
      }
      return { sessionId: sid, identify, experiment: exp };
    } catch (e) {
      await stop();
      if (signal.aborted) throw abortError(reason);
      throw e;
    }
  })();

  return {
    done,
    get experiment() { return exp; },
    /** @param {string} why */
    abort(why) {
      if (signal.aborted) return;
      reason = why;
      ac.abort();
      stop();
    },
  };
}
