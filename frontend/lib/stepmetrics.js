// Step-response metrics of a recorded run, for comparing sessions. Pure functions on
// arrays (no DOM), unit-tested in tests/e2e/test_stepmetrics.py.
//
// A step from `from` to `to` starting at t0; the response y normalised as
//   yₙ(t) = (y(t) − from) / (to − from)
// * rise time: from yₙ first reaching 0.1 to yₙ first reaching 0.9 (linear interpolation), s
// * overshoot: (max yₙ − 1) × 100 %, 0 when yₙ never exceeds 1
// * settling time: from t0 until yₙ stays within ±band (2 %) of 1 for the rest of the window, s
//   (null when it is still outside at the window's end)
// * residual vibration: RMS about its mean of a vibration signal v (the arm's tip deflection,
//   or the joint's own error) from the settling instant to the window's end

/**
 * @typedef {object} Step
 * @property {number} t0      when the step starts (session clock), s
 * @property {string} key     the setpoint it changes (theta, theta1, theta2, d3)
 * @property {number} from    reference before the step
 * @property {number} to      target
 * @property {string} source  "event" or "channel"
 */

/**
 * The first setpoint change of a session: from its recorded events when it has them
 * (the planned move's `t0` and target), else from the setpoint channel.
 * @param {{t: number|null, kind: string, payload: any}[]} events
 * @param {string[]} keys  setpoint keys in the payload (arm ["theta"], SCARA ["theta1", "theta2", "d3"])
 * @param {{t: ArrayLike<number>, sp: Record<string, ArrayLike<number>>}} [channels] t and the setpoint channels per key
 * @returns {Step|null}
 */
export function firstStep(events, keys, channels) {
  const initial = (key) => {
    const sp = channels?.sp?.[key];
    return sp && sp.length ? sp[0] : 0;
  };
  for (const e of events || []) {
    if (e.kind !== 'setpoint' || !e.payload) continue;
    const p = e.payload;
    const t0 = Number.isFinite(p.t0) ? p.t0 : e.t;
    if (!Number.isFinite(t0)) continue;
    let best = null;
    for (const k of keys) {
      if (!Number.isFinite(p[k])) continue;
      const from = valueAt(channels?.t, channels?.sp?.[k], t0) ?? initial(k);
      if (!best || Math.abs(p[k] - from) > Math.abs(best.to - best.from)) best = { t0, key: k, from, to: p[k], source: 'event' };
    }
    if (best && Math.abs(best.to - best.from) > 1e-9) return best;
  }
  if (!channels?.t) return null;
  let best = null;
  for (const k of keys) {
    const sp = channels.sp?.[k];
    if (!sp || !sp.length) continue;
    const i = firstChange(sp, 1e-9);
    if (i < 0) continue;
    const j = settleIndex(sp, i);
    const cand = { t0: channels.t[i], key: k, from: sp[i - 1 >= 0 ? i - 1 : 0], to: sp[j], source: 'channel' };
    if (!best || cand.t0 < best.t0) best = cand;
  }
  return best;
}

/**
 * @param {ArrayLike<number>} t s @param {ArrayLike<number>} y the response
 * @param {{t0: number, from: number, to: number}} step
 * @param {{band?: number, vibration?: ArrayLike<number>}} [opts] band (fraction of the step), vibration signal v
 * @returns {{rise_time: number|null, overshoot_pct: number|null, settling_time: number|null,
 *            residual_vibration: number|null, final_error: number|null}}
 */
export function stepMetrics(t, y, step, opts = {}) {
  const band = opts.band ?? 0.02;
  const span = step.to - step.from;
  const none = { rise_time: null, overshoot_pct: null, settling_time: null, residual_vibration: null, final_error: null };
  if (!(Math.abs(span) > 0) || !t.length) return none;
  let i0 = 0;
  while (i0 < t.length && t[i0] < step.t0) i0++;
  if (i0 >= t.length - 1) return none;
  const yn = (i) => (y[i] - step.from) / span;

  const t10 = crossing(t, yn, i0, 0.1);
  const t90 = t10 == null ? null : crossing(t, yn, i0, 0.9);
  let peak = -Infinity;
  for (let i = i0; i < t.length; i++) if (yn(i) > peak) peak = yn(i);

  let lastOut = -1;
  for (let i = t.length - 1; i >= i0; i--) {
    if (!(Math.abs(yn(i) - 1) <= band)) { lastOut = i; break; }
  }
  let settling;
  if (lastOut === t.length - 1) settling = null;
  else if (lastOut < 0) settling = 0;
  else {
    // interpolate where |yₙ − 1| comes back to the band between lastOut and lastOut + 1
    const a = Math.abs(yn(lastOut) - 1) - band;
    const b = Math.abs(yn(lastOut + 1) - 1) - band;
    const f = a - b > 0 ? a / (a - b) : 1;
    settling = t[lastOut] + f * (t[lastOut + 1] - t[lastOut]) - step.t0;
  }

  let residual = null;
  if (opts.vibration && settling != null) {
    const from = step.t0 + settling;
    const v = [];
    for (let i = i0; i < t.length; i++) if (t[i] >= from && Number.isFinite(opts.vibration[i])) v.push(opts.vibration[i]);
    if (v.length >= 2) residual = rmsAboutMean(v);
  }
  const nTail = Math.max(1, Math.floor((t.length - i0) / 10));
  let tail = 0;
  for (let i = t.length - nTail; i < t.length; i++) tail += y[i];
  return {
    rise_time: t10 != null && t90 != null ? t90 - t10 : null,
    overshoot_pct: Number.isFinite(peak) ? Math.max(0, (peak - 1) * 100) : null,
    settling_time: settling,
    residual_vibration: residual,
    final_error: tail / nTail - step.to,
  };
}

/** RMS of v about its mean. */
export function rmsAboutMean(v) {
  let m = 0;
  for (const x of v) m += x;
  m /= v.length;
  let s = 0;
  for (const x of v) s += (x - m) * (x - m);
  return Math.sqrt(s / v.length);
}

/**
 * Linear interpolation of (tSrc, ySrc) at tDst; NaN outside tSrc's range. tSrc, tDst increasing.
 * @returns {Float64Array}
 */
export function resample(tSrc, ySrc, tDst) {
  const out = new Float64Array(tDst.length);
  let j = 0;
  for (let i = 0; i < tDst.length; i++) {
    const x = tDst[i];
    if (x < tSrc[0] || x > tSrc[tSrc.length - 1]) { out[i] = NaN; continue; }
    while (j < tSrc.length - 2 && tSrc[j + 1] < x) j++;
    const t0 = tSrc[j];
    const t1 = tSrc[j + 1] ?? t0;
    const a = t1 > t0 ? (x - t0) / (t1 - t0) : 0;
    out[i] = ySrc[j] + a * ((ySrc[j + 1] ?? ySrc[j]) - ySrc[j]);
  }
  return out;
}

function crossing(t, yn, i0, level) {
  if (yn(i0) >= level) return t[i0];
  for (let i = i0 + 1; i < t.length; i++) {
    const a = yn(i - 1);
    const b = yn(i);
    if (b >= level) return t[i - 1] + (b > a ? (level - a) / (b - a) : 0) * (t[i] - t[i - 1]);
  }
  return null;
}

function valueAt(t, v, at) {
  if (!t || !v || !t.length) return null;
  let i = 0;
  while (i < t.length - 1 && t[i + 1] <= at) i++;
  return t[i] <= at ? v[i] : null;
}

function firstChange(v, tol) {
  for (let i = 1; i < v.length; i++) if (Math.abs(v[i] - v[0]) > tol) return i;
  return -1;
}

/** Index where a ramp that started at i has stopped moving (the target). */
function settleIndex(v, i) {
  let j = i;
  while (j < v.length - 1 && Math.abs(v[j + 1] - v[j]) > 1e-12) j++;
  return j;
}
