// Feedback where the user acted: the server's refusal in words beside the control,
// the field it names marked invalid, and progress bars for long work.

import { ApiError } from '../api.js';

/**
 * Show an error in `el` (a live region beside the control that caused it).
 * With `form`, the input whose name is the field the server names gets aria-invalid
 * and is described by the message.
 * @param {HTMLElement} el @param {any} err @param {HTMLFormElement|HTMLElement} [form]
 */
export function showError(el, err, form) {
  const message = err instanceof Error ? err.message : String(err);
  const status = err instanceof ApiError ? err.status : null;
  el.textContent = status === 403 ? `${message} (you are using the viewer token)` : message;
  el.hidden = false;
  el.classList.add('error-text');
  el.setAttribute('role', 'alert');
  if (form && err instanceof ApiError && err.field) {
    const input = form.querySelector(`[name="${CSS.escape(err.field)}"]`);
    if (input) {
      input.setAttribute('aria-invalid', 'true');
      if (el.id) input.setAttribute('aria-describedby', el.id);
    }
  }
}

/** @param {HTMLElement} el @param {HTMLElement} [form] */
export function clearError(el, form) {
  el.textContent = '';
  form?.querySelectorAll('[aria-invalid]').forEach((i) => i.removeAttribute('aria-invalid'));
}

/**
 * A labelled progress bar; `set(null)` makes it indeterminate.
 * @param {HTMLElement} parent @param {string} label
 */
export function progressBar(parent, label) {
  const wrap = document.createElement('div');
  wrap.className = 'progress';
  const lab = document.createElement('span');
  lab.className = 'progress-label';
  const bar = document.createElement('progress');
  bar.max = 1;
  bar.setAttribute('aria-label', label);
  wrap.append(bar, lab);
  parent.append(wrap);
  return {
    /** @param {number|null} fraction 0–1, or null (unknown) @param {string} [text] */
    set(fraction, text) {
      if (fraction == null) bar.removeAttribute('value');
      else bar.value = Math.max(0, Math.min(1, fraction));
      lab.textContent = text ?? (fraction == null ? label : `${label} ${Math.round(fraction * 100)} %`);
    },
    done(text) { bar.value = 1; lab.textContent = text ?? `${label}: done`; setTimeout(() => wrap.remove(), 2500); },
    fail() { wrap.remove(); },
    el: wrap,
  };
}

/** Human bytes. */
export function bytes(n) {
  if (n < 1024) return `${n} B`;
  if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / 1024 / 1024).toFixed(1)} MiB`;
}

/** Save a blob as a file (the browser's download). */
export function saveBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/** Tiny element builder: h('div', {class: 'x'}, 'text', child). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v == null || v === false) continue;
    if (k === 'class') el.className = v;
    else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'dataset') Object.assign(el.dataset, v);
    else if (v === true) el.setAttribute(k, '');
    else el.setAttribute(k, String(v));
  }
  for (const c of children.flat()) if (c != null && c !== false) el.append(c instanceof Node ? c : String(c));
  return el;
}
