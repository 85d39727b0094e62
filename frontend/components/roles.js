// Roles in the UI: with the viewer token every operator control (marked `data-operator`) is
// disabled and says why, in its tooltip and in a short note beside each button. The server
// stays the authority (it answers 403 whatever the page shows); this only spares the viewer a
// button that can only fail. Pages mark their controls with `operatorOnly(el)` and need do
// nothing else: an observer re-applies the rule to whatever the page renders or re-enables.

export const OPERATOR_NOTE = 'needs the operator token';
export const OPERATOR_WHY = 'Needs the operator token: this page was opened with the viewer token, which only reads.';
export const ESTOP_VIEWER = 'The E-stop needs the operator token: you are watching with the viewer token. '
  + 'Use the hardware E-stop on the bench, or ask the operator.';

let role = null;
let observer = null;
let pending = false;

/** Mark controls as operator-only (returns the first, for chaining in h(...) trees). */
export function operatorOnly(...els) {
  for (const el of els) if (el) el.dataset.operator = '';
  return els[0];
}

/** @returns {'operator'|'viewer'|null} the role the server told us (null: not known yet) */
export function currentRole() { return role; }

/** Set the role (from GET /api/status) and keep the page in line with it. */
export function setRole(r) {
  if (r === role) return;
  role = r;
  document.body.dataset.role = r ?? '';
  if (!observer) {
    observer = new MutationObserver(schedule);
  }
  apply();
}

const OBSERVE = { subtree: true, childList: true, attributes: true, attributeFilter: ['disabled'] };

function schedule() {
  if (pending) return;
  pending = true;
  // a task, not a microtask: whatever the page does, the rule never starves its rendering
  setTimeout(() => { pending = false; apply(); }, 0);
}

function apply() {
  // our own changes must not wake the observer again
  observer?.disconnect();
  try { applyRule(); } finally { observer?.observe(document.body, OBSERVE); }
}

function applyRule() {
  const viewer = role === 'viewer';
  for (const el of document.querySelectorAll('[data-operator]')) {
    if (viewer) {
      if (!el.disabled) el.disabled = true;
      if (el.title !== OPERATOR_WHY) { el.dataset.titleWas = el.title; el.title = OPERATOR_WHY; }
      if (el.tagName === 'BUTTON' && !el.nextElementSibling?.classList.contains('role-note')) {
        const note = document.createElement('span');
        note.className = 'role-note';
        note.textContent = OPERATOR_NOTE;
        el.after(note);
      }
    } else if (el.title === OPERATOR_WHY) {
      el.title = el.dataset.titleWas ?? '';
      if (el.nextElementSibling?.classList.contains('role-note')) el.nextElementSibling.remove();
    }
  }
}
