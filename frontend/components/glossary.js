// Words for students: a glossary popover for the terms and references the pages use (ζ, MAC,
// NRMSE, fit %, the thesis's "seed 001", equation numbers such as (1.7)–(1.8)). A term is a small
// button beside the word; it opens a native popover (Popover API: Esc or a click elsewhere closes
// it) with what the word means and where it comes from. Text from the server that quotes an
// equation number or a seed is passed through `explainText`, so no number is left without its meaning.

import { h } from './feedback.js';

/** key → [title, explanation]. Sources: docs/physics-notes.md (shipped with the project), spec §3. */
export const GLOSSARY = {
  zeta: ['ζ, the damping ratio', 'How fast a vibration dies out, as a fraction of critical damping: the amplitude falls by '
    + 'e^(−2πζ) per cycle (ζ = 0.01 loses about 6 % per cycle). The characterise page measures it three ways (fit, half-power '
    + 'bandwidth, log decrement); the analysis page fits it as the "modal damping" effect. Both are the same ζ of the bending '
    + 'modes, but measured on different records (a free ring-down vs. the whole record under control), so they agree only when '
    + 'the damping does not depend on amplitude or on the hub\'s motion.'],
  mac: ['MAC, the modal assurance criterion', 'How alike two mode shapes are, from 0 (unrelated) to 1 (the same shape up to '
    + 'scale): MAC = |φ₁ᵀφ₂|² / ((φ₁ᵀφ₁)(φ₂ᵀφ₂)). Above about 0.9 the measured shape and the model\'s are taken to be the same mode.'],
  nrmse: ['NRMSE and fit %', 'NRMSE = ‖y − ŷ‖ / ‖y − ȳ‖: the model\'s error relative to the signal\'s own variation. '
    + 'Fit % = 100 (1 − NRMSE), as MATLAB\'s compare: 100 % predicts every sample, 0 % is no better than the mean, '
    + 'negative is worse than the mean.'],
  seed001: ['seed 001: the thesis', 'The lab\'s name for the thesis this rig comes from (a flexible single-link arm, '
    + 'Chulalongkorn University), kept as OCR text; its appendices are cited by letter: A the motor datasheet, B the measured '
    + 'mode shapes (25 trials per mode), D estimation and control, G the least-squares fits. The numbers are in '
    + 'data/thesis/ as CSV files.'],
  seed000: ['seed 000', 'The lab\'s name for the paper the arm\'s equations come from (the assumed-modes model of the '
    + 'flexible arm); its equation numbers, e.g. (1.7), are quoted by docs/physics-notes.md.'],
  seed002: ['seed 002', 'The lab\'s name for the description of the SCARA robot "Chula 2" (its kinematics and dynamics).'],
  eq17: ['equations (1.7)–(1.8)', 'The flexible arm\'s nonlinear equations of motion (docs/physics-notes.md §1): (1.7) the hub, '
    + '(J_T + qᵀNq) θ̈ + hᵀq̈ + 2θ̇ qᵀNq̇ = τ; (1.8) the bending modes, h θ̈ + M q̈ + (K − θ̇²N) q = 0. θ is the hub angle, q the '
    + 'modal coordinates, τ the motor torque; the θ̇² term softens the beam when the hub spins fast.'],
};

/** One sentence relating the two damping figures a student meets (characterise vs. analysis). */
export const DAMPING_RELATION = 'The characterise page\'s ζ is the total damping of a mode measured on a free ring-down '
  + '(the structure, the air and, through the coupling, the hub\'s friction and control all take energy out); the analysis\'s '
  + '"modal damping" ζ (defined, like the measured one, on the modes of the released arm) is only what has to be added to this model, on this record, on top of the damping the model already '
  + 'has from the hub and the controller, so the two differ and the measured ζ is usually the larger.';

let counter = 0;

/**
 * A term with its popover: `word` shown, a ⓘ button that opens the explanation.
 * @param {keyof typeof GLOSSARY} key @param {string} [word] the text shown (default: the term's own)
 */
export function term(key, word) {
  const [title, text] = GLOSSARY[key];
  const id = `gloss-${key}-${++counter}`;
  const pop = h('div', { id, class: 'glossary-pop', popover: 'auto', role: 'note', 'data-term': key },
    h('strong', {}, title), h('p', {}, text));
  const btn = h('button', { type: 'button', class: 'term', popovertarget: id, 'aria-label': `what is ${title}?`,
    title: `what is ${title}?`, 'data-term': key }, 'ⓘ');
  btn.addEventListener('click', () => {
    // place it under its button (no anchor positioning in every browser yet)
    requestAnimationFrame(() => {
      const r = btn.getBoundingClientRect();
      pop.style.left = `${Math.max(8, Math.min(window.innerWidth - 380, r.left - 20))}px`;
      pop.style.top = `${r.bottom + 6}px`;
    });
  });
  return h('span', { class: 'term-wrap' }, word ?? '', btn, pop);
}

const REFS = [
  [/\(1\.7\)\s*[–-]\s*\(1\.8\)/, 'eq17'],
  [/seed 001(?: appendix [A-Z])?/i, 'seed001'],
  [/seed 000/i, 'seed000'],
  [/seed 002/i, 'seed002'],
];

/**
 * Text (e.g. the server's model name "nonlinear (1.7)–(1.8) …") as nodes, each equation number or
 * seed followed by its glossary button.
 * @param {string} text @returns {(string|Node)[]}
 */
export function explainText(text) {
  const out = [];
  let rest = String(text ?? '');
  for (;;) {
    let best = null;
    for (const [re, key] of REFS) {
      const m = re.exec(rest);
      if (m && (!best || m.index < best.m.index)) best = { m, key };
    }
    if (!best) { if (rest) out.push(rest); return out; }
    if (best.m.index) out.push(rest.slice(0, best.m.index));
    out.push(term(best.key, best.m[0]));
    rest = rest.slice(best.m.index + best.m[0].length);
  }
}
