// Words and units for the analysis pages: what each measured channel is, what each effect
// of spec §3 is called and what its parameters mean, and numbers written with their
// uncertainty. The server speaks SI (spec §3 units); `scale`/`shown` only change display.

/**
 * @typedef {object} ChannelInfo
 * @property {string} symbol   e.g. "θ̇"
 * @property {string} name     e.g. "hub rate"
 * @property {string} unit     shown unit, e.g. "µε"
 * @property {number} scale    shown = SI value × scale
 */

/** @type {Record<string, ChannelInfo>} */
export const CHANNELS = {
  theta: { symbol: 'θ', name: 'hub angle', unit: 'rad', scale: 1 },
  theta_dot: { symbol: 'θ̇', name: 'hub rate', unit: 'rad/s', scale: 1 },
  eps1: { symbol: 'ε₁', name: 'strain at gauge 1', unit: 'µε', scale: 1e6 },
  eps2: { symbol: 'ε₂', name: 'strain at gauge 2', unit: 'µε', scale: 1e6 },
  eps3: { symbol: 'ε₃', name: 'strain at gauge 3', unit: 'µε', scale: 1e6 },
  eps4: { symbol: 'ε₄', name: 'strain at gauge 4', unit: 'µε', scale: 1e6 },
  theta1: { symbol: 'θ₁', name: 'joint 1 angle', unit: 'rad', scale: 1 },
  theta2: { symbol: 'θ₂', name: 'joint 2 angle', unit: 'rad', scale: 1 },
  d3: { symbol: 'd₃', name: 'quill position', unit: 'mm', scale: 1000 },
  theta1_dot: { symbol: 'θ̇₁', name: 'joint 1 rate', unit: 'rad/s', scale: 1 },
  theta2_dot: { symbol: 'θ̇₂', name: 'joint 2 rate', unit: 'rad/s', scale: 1 },
  d3_dot: { symbol: 'ḋ₃', name: 'quill speed', unit: 'mm/s', scale: 1000 },
  torque: { symbol: 'τ', name: 'hub torque command', unit: 'N m', scale: 1 },
  q1: { symbol: 'q₁', name: 'mode 1 (from the strains)', unit: 'mm', scale: 1000 },
  q2: { symbol: 'q₂', name: 'mode 2 (from the strains)', unit: 'mm', scale: 1000 },
  q1_dot: { symbol: 'q̇₁', name: 'mode 1 rate', unit: 'mm/s', scale: 1000 },
  q2_dot: { symbol: 'q̇₂', name: 'mode 2 rate', unit: 'mm/s', scale: 1000 },
  theta_hat: { symbol: 'θ̂', name: 'hub angle estimate', unit: 'rad', scale: 1 },
  setpoint: { symbol: 'θ_ref', name: 'hub-angle setpoint', unit: 'rad', scale: 1 },
  tau1: { symbol: 'τ₁', name: 'joint 1 torque', unit: 'N m', scale: 1 },
  tau2: { symbol: 'τ₂', name: 'joint 2 torque', unit: 'N m', scale: 1 },
  f3: { symbol: 'f₃', name: 'quill force', unit: 'N', scale: 1 },
};

/** The one table of channel labels: every page names a channel through this (no raw ids in the UI). @param {string} c */
export function channel(c) {
  return CHANNELS[c] ?? { symbol: c, name: c, unit: '?', scale: 1 };
}

/**
 * @typedef {object} ParamInfo
 * @property {string} symbol
 * @property {string} unit    SI, as the server takes it
 * @property {string} [shown] display unit, when different
 * @property {number} [scale] shown = SI × scale
 * @property {boolean} [integer]
 */

/** Effect ids of spec §3 → a name a student reads, and their parameters. */
export const EFFECTS = {
  hub_coulomb_friction: { name: 'Coulomb friction at the hub', params: { torque: { symbol: 'T_c', unit: 'N m' } } },
  hub_viscous_friction: { name: 'Viscous friction at the hub', params: { coefficient: { symbol: 'b', unit: 'N m s/rad' } } },
  modal_damping: { name: 'Damping of the bending modes', params: { ratio: { symbol: 'ζ', unit: '–' } } },
  extra_mode: { name: 'Bending modes the model leaves out', params: { count: { symbol: 'modes added', unit: '', integer: true } } },
  tip_payload: { name: 'An extra mass at the tip', params: { mass: { symbol: 'm', unit: 'kg', shown: 'g', scale: 1000 } } },
  amplifier_lag: { name: 'Lag in the amplifier', params: { time_constant: { symbol: 'τ', unit: 's', shown: 'ms', scale: 1000 } } },
  torque_saturation: { name: 'Torque saturation', params: { limit: { symbol: 'τ_max', unit: 'N m' } } },
  sensor_delay: { name: 'Delay in the sensors', params: { delay: { symbol: 'Δt', unit: 's', shown: 'ms', scale: 1000 } } },
  gauge_offset: { name: 'Strain-gauge offsets', params: { offsets: { symbol: 'ε₀', unit: '–', shown: 'µε', scale: 1e6 } } },
  base_tilt: { name: 'A tilted base (gravity acts)', params: {
    angle: { symbol: 'tilt', unit: 'rad', shown: '°', scale: 180 / Math.PI },
    azimuth: { symbol: 'azimuth', unit: 'rad', shown: '°', scale: 180 / Math.PI } } },
  hub_compliance: { name: 'A spring in the drive (compliant hub)', params: { stiffness: { symbol: 'k', unit: 'N m/rad' } } },
  backlash: { name: 'Backlash between motor and hub', params: { width: { symbol: 'dead band', unit: 'rad', shown: 'mrad', scale: 1000 } } },
  joint_viscous_friction: { name: 'Viscous friction in the joints', params: { coefficients: { symbol: 'b', unit: 'N m s/rad (N s/m for d₃)' } } },
  joint_coulomb_friction: { name: 'Coulomb friction in the joints', params: { torques: { symbol: 'T_c', unit: 'N m (N for d₃)' } } },
  payload: { name: 'A payload at the end effector', params: { mass: { symbol: 'm', unit: 'kg' } } },
};

/** @param {string} id */
export function effectName(id) { return EFFECTS[id]?.name ?? id.replace(/_/g, ' '); }

/** @param {string} id @param {string} p */
export function paramInfo(id, p) { return EFFECTS[id]?.params?.[p] ?? { symbol: p, unit: '' }; }

/** A number with about `sig` significant digits (exponent form for the very small or large). */
export function num(v, sig = 4) {
  if (v == null || !Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a === 0) return '0';
  if (a < 1e-4 || a >= 1e6) return v.toExponential(sig - 1);
  return Number(v.toPrecision(sig)).toString();
}

/**
 * "0.01498 ± 0.00006": the value to the uncertainty's second significant digit.
 * @param {number} v @param {number|null|undefined} s
 */
export function pm(v, s) {
  if (!Number.isFinite(v)) return '–';
  if (!(s > 0) || !Number.isFinite(s)) return num(v);
  const d = Math.max(0, Math.min(12, 1 - Math.floor(Math.log10(s))));
  if (Math.abs(v) >= 1e6) return `${v.toExponential(3)} ± ${s.toExponential(1)}`;
  return `${v.toFixed(d)} ± ${s.toFixed(d)}`;
}

/**
 * One fitted parameter in words with its display unit: "ζ = 0.014980 ± 0.000006".
 * @param {string} effect @param {string} p @param {any} value @param {any} sigma
 */
export function describeParam(effect, p, value, sigma) {
  const info = paramInfo(effect, p);
  const k = info.scale ?? 1;
  const unit = info.shown ?? info.unit;
  const u = unit && unit !== '–' ? ` ${unit}` : '';
  if (Array.isArray(value)) {
    const parts = value.map((v, i) => (Array.isArray(sigma) && sigma[i] > 0 ? pm(v * k, sigma[i] * k) : num(v * k, 3)));
    return `${info.symbol} = [${parts.join(', ')}]${u}`;
  }
  if (info.integer) return `${value} ${info.symbol}`;
  return `${info.symbol} = ${typeof sigma === 'number' && sigma > 0 ? pm(value * k, sigma * k) : num(value * k)}${u}`;
}

/** Percent with one decimal. */
export function pct(v) { return Number.isFinite(v) ? `${v.toFixed(1)} %` : '–'; }
