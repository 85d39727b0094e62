// The dashboard's entry point: token, router, navigation, the E-stop, status polling.
// Pages live in views/*.js (one ES module each); the REST/WebSocket client is api.js.

import { Api, ApiError, findToken } from './api.js';
import { Router } from './router.js';
import { showError, clearError } from './components/feedback.js';
import { ESTOP_VIEWER, currentRole, operatorOnly, setRole } from './components/roles.js';

/** The pages. Analysis (issue 8) and characterise (issue 9) add their entries here. */
const ROUTES = [
  { pattern: /^\/live$/, module: './views/live.js', nav: 'live' },
  { pattern: /^\/sessions$/, module: './views/sessions.js', nav: 'sessions' },
  { pattern: /^\/replay\/([0-9a-f]+)$/, module: './views/replay.js', nav: 'sessions' },
  { pattern: /^\/compare\/([0-9a-f]+)\/([0-9a-f]+)$/, module: './views/compare.js', nav: 'sessions' },
  { pattern: /^\/characterise$/, module: './views/characterise.js', nav: 'characterise' },
  { pattern: /^\/analysis\/([0-9a-f]+)$/, module: './views/analysis.js', nav: 'sessions' },
];
const NAV = [
  { id: 'live', label: 'Live', href: '#/live' },
  { id: 'sessions', label: 'Sessions', href: '#/sessions' },
  { id: 'characterise', label: 'Characterise', href: '#/characterise' },
];
const STATUS_EVERY_MS = 2000;

/**
 * What every view receives.
 * @typedef {object} AppContext
 * @property {Api} api
 * @property {Router} router
 * @property {() => Promise<any[]>} rigs        GET /api/rigs, fetched once
 * @property {() => any} status                 the last GET /api/status
 * @property {(fn: (s: any) => void) => () => void} onStatus   subscribe; returns the unsubscribe
 * @property {() => Promise<void>} refreshStatus
 * @property {(msg: string) => void} toast
 * @property {(win: Window) => void} armEstopKey   Esc in that window (e.g. the 3D view's frame) triggers the E-stop
 */

const api = new Api(findToken());
let lastStatus = null;
const statusListeners = new Set();
let rigsPromise = null;

const ctx = /** @type {AppContext} */ ({
  api,
  router: null,
  rigs: () => (rigsPromise ??= api.get('/api/rigs').catch((e) => { rigsPromise = null; throw e; })),
  status: () => lastStatus,
  onStatus(fn) { statusListeners.add(fn); if (lastStatus) fn(lastStatus); return () => statusListeners.delete(fn); },
  refreshStatus,
  toast,
  armEstopKey,
});

function toast(msg) {
  const el = document.getElementById('toast');
  el.textContent = msg;
  el.classList.add('show');
  clearTimeout(toast._t);
  toast._t = setTimeout(() => el.classList.remove('show'), 4000);
}

/**
 * The dedicated E-stop endpoint, from GET /api/status's `estop_endpoint`: a thread of its own in the
 * web process that sets the stop flag in the loop's shared memory without waiting for the event loop.
 * Same host as this page, its own port. Null while unknown (then the E-stop goes to /api/estop).
 */
let estopUrl = null;
let estopWarmedAt = 0;
const ESTOP_WARM_MS = 30 * 60 * 1000;   // well inside the endpoint's preflight Max-Age (2 h)

function learnEstopEndpoint(ep) {
  if (!ep || !ep.port) { estopUrl = null; return; }
  const url = `${location.protocol}//${location.hostname}:${ep.port}${ep.path || '/estop'}`;
  if (url !== estopUrl) { estopUrl = url; estopWarmedAt = 0; }
  if (Date.now() - estopWarmedAt > ESTOP_WARM_MS && api.token) {
    // a GET with the token: its CORS preflight caches POST + Authorization, so the E-stop is one request
    estopWarmedAt = Date.now();
    // the body is read to its end: an unread body leaves the request open in the browser
    // (the connection is not reusable for the E-stop, and the page never counts as idle)
    fetch(estopUrl, { headers: api.headers() }).then((res) => res.text()).catch(() => { estopWarmedAt = 0; });
  }
}

/**
 * Fire the E-stop in one request: the dedicated endpoint, else (unreachable, unknown) POST /api/estop.
 * @returns {Promise<{via: 'endpoint'|'api', latch?: any, flagged?: string[]}>}
 */
async function fireEstop() {
  if (estopUrl) {
    let res = null;
    try {
      // no `cache: 'no-store'`: Chromium skips its CORS preflight cache for such a request (a second
      // round trip at the worst moment); a POST is never served from the HTTP cache anyway
      res = await fetch(estopUrl, { method: 'POST', headers: api.headers() });
    } catch { res = null; }   // not reachable (a proxy in between, a firewall): the fallback below
    if (res && res.ok) return { via: 'endpoint', ...(await res.json()) };
    if (res && (res.status === 401 || res.status === 403)) {
      const body = await res.json().catch(() => ({}));
      throw new ApiError(res.status, body.detail || `E-stop refused (${res.status})`);
    }
  }
  return { via: 'api', latch: await api.post('/api/estop') };
}

async function refreshStatus() {
  const conn = document.getElementById('conn');
  try {
    lastStatus = await api.get('/api/status');
    learnEstopEndpoint(lastStatus.estop_endpoint);
    conn.textContent = `server ${lastStatus.version} · ${lastStatus.experiments.length} running`
      + (lastStatus.role ? ` · ${lastStatus.role}` : '');
    conn.className = 'conn ok';
    if (lastStatus.role) setViewerUi(lastStatus.role);
    renderLatch(lastStatus.estop);
    renderStore(lastStatus.store);
    for (const fn of statusListeners) fn(lastStatus);
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) askToken(e.message);
    conn.textContent = e instanceof ApiError && e.status === 0 ? 'server unreachable' : `status: ${e.message}`;
    conn.className = 'conn bad';
  }
}

/** The session store's banner: shown while it is not ok (recording goes on into the local spool). */
function renderStore(store) {
  const box = document.getElementById('store-banner');
  box.hidden = !store || store.ok;
  if (store && !store.ok) {
    const since = store.since ? ` since ${new Date(store.since).toLocaleTimeString()}` : '';
    box.textContent = `Session store (${store.backend}) unavailable${since}: ${store.reason ?? 'unknown reason'}. ` +
      `Recording goes on into the local spool (${store.spooled_chunks} chunks waiting); ` +
      'sessions cannot be listed or opened until it is back.';
  }
}

function renderLatch(estop) {
  const box = document.getElementById('latch');
  box.hidden = !estop.latched;
  document.body.classList.toggle('latched', !!estop.latched);
  if (estop.latched) {
    const since = estop.since ? new Date(estop.since).toLocaleTimeString() : '';
    document.getElementById('latch-info').textContent =
      `by ${estop.by ?? '?'} at ${since}: no experiment starts and no setpoint or gains change is accepted until it is reset.`;
  }
}

/** The role's wording on the E-stop and the page (see docs/dashboard.md, "The E-stop"). */
function setViewerUi(role) {
  setRole(role);
  const btn = document.getElementById('estop');
  const viewer = role === 'viewer';
  btn.setAttribute('aria-disabled', String(viewer));
  btn.title = viewer ? ESTOP_VIEWER : 'Emergency stop: stops every running experiment and latches (key: Esc)';
  const banner = document.getElementById('role-banner');
  banner.hidden = !viewer;
  banner.textContent = viewer ? 'You are watching with the viewer token: you can read, replay and analyse; '
    + 'what moves the rigs (start, setpoint, gains, E-stop, import, delete) needs the operator token.' : '';
}

async function estop() {
  const btn = document.getElementById('estop');
  if (currentRole() === 'viewer') {
    // refused, not sent: a viewer may be anywhere, not at the bench (docs/dashboard.md)
    toast(ESTOP_VIEWER);
    const err = document.getElementById('estop-viewer');
    err.textContent = ESTOP_VIEWER;
    err.hidden = false;
    clearTimeout(estop._t);
    estop._t = setTimeout(() => { err.hidden = true; }, 8000);
    return;
  }
  btn.classList.add('firing');
  try {
    const out = await fireEstop();
    const latch = out.latch ?? { latched: true, since: new Date().toISOString(), by: 'operator',
                                 stopped: out.flagged ?? [] };
    renderLatch(latch);
    toast(`E-stop: ${latch.stopped.length} experiment(s) stopped`);
    document.dispatchEvent(new CustomEvent('armlab:estop', { detail: latch }));
  } catch (e) {
    toast(e instanceof ApiError && e.status === 403 ? ESTOP_VIEWER : `E-STOP FAILED: ${e.message}`);
    showError(document.getElementById('latch-error'), e);
    document.getElementById('latch').hidden = false;
  } finally {
    btn.classList.remove('firing');
    refreshStatus();
  }
}

function askToken(message) {
  const box = document.getElementById('token-form');
  box.hidden = false;
  document.getElementById('token-error').textContent = message || '';
}

/** Esc triggers the E-stop anywhere: this document and same-origin frames (the 3D view). */
function armEstopKey(win) {
  win.addEventListener('keydown', (e) => {
    if (e.key === 'Escape' && !e.repeat) { e.preventDefault(); estop(); }
  }, true);
}

function renderNav() {
  const ul = document.getElementById('nav');
  ul.replaceChildren(...NAV.map((n) => {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = n.href;
    a.textContent = n.label;
    a.dataset.nav = n.id;
    li.append(a);
    return li;
  }));
}

function init() {
  renderNav();
  document.getElementById('estop').addEventListener('click', estop);
  operatorOnly(document.getElementById('latch-reset'));
  armEstopKey(window);
  document.getElementById('latch-reset').addEventListener('click', async () => {
    const err = document.getElementById('latch-error');
    clearError(err);
    try {
      renderLatch(await api.post('/api/estop/reset'));
      toast('E-stop reset');
    } catch (e) { showError(err, e); }
    refreshStatus();
  });
  document.querySelector('#token-form form').addEventListener('submit', (e) => {
    e.preventDefault();
    api.setToken(document.getElementById('token-input').value.trim());
    document.getElementById('token-form').hidden = true;
    rigsPromise = null;
    refreshStatus();
    router.resolve();
  });
  if (!api.token) askToken('No token: open the URL printed by armlab serve, or paste a token here.');

  const router = new Router(document.getElementById('view'), ROUTES, ctx);
  ctx.router = router;
  router.onchange = (route) => {
    for (const a of document.querySelectorAll('#nav a')) {
      if (a.dataset.nav === route.nav) a.setAttribute('aria-current', 'page');
      else a.removeAttribute('aria-current');
    }
  };
  refreshStatus();
  setInterval(refreshStatus, STATUS_EVERY_MS);
  router.start();
  // for tests and the benchmark: the app's context (no secrets beyond what the page holds)
  window.armlab = { ctx, router };
}

init();
