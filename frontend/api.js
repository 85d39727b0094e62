// The one client of the lab server: REST (fetch, with the token as a Bearer header),
// telemetry and replay over WebSocket, downloads and uploads with progress.
// Every refusal becomes an ApiError whose `message` is the server's own words
// (for a 422: "<field> = <value>: <rule>", one line per problem).

const TOKEN_KEY = 'armlab_token';

/** @typedef {{loc?: (string|number)[], msg: string, type?: string, input?: any, line?: number, column?: string}} FieldError */

export class ApiError extends Error {
  /**
   * @param {number} status HTTP status (0: the server could not be reached)
   * @param {string} message the server's words
   * @param {FieldError[]} fields for a 422: each problem, with the field it names
   */
  constructor(status, message, fields = []) {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.fields = fields;
  }

  /** The field a 422 names (the last element of `loc` that is a string), else null. */
  get field() {
    const loc = this.fields[0]?.loc || [];
    for (let i = loc.length - 1; i >= 0; i--) if (typeof loc[i] === 'string' && loc[i] !== 'body') return loc[i];
    return null;
  }
}

/**
 * Words for a response body's `detail` (a string, or FastAPI's list of errors).
 * @param {any} detail
 * @returns {{message: string, fields: FieldError[]}}
 */
export function describeDetail(detail) {
  if (detail == null) return { message: '', fields: [] };
  if (typeof detail === 'string') return { message: detail, fields: [] };
  if (Array.isArray(detail)) {
    const fields = detail.map((d) => (typeof d === 'string' ? { msg: d } : d));
    const lines = fields.map((d) => {
      const loc = (d.loc || []).filter((p) => p !== 'body' && p !== 'query');
      const msg = String(d.msg ?? '');
      // the server's messages name their field already ("theta = 10: outside …"); pydantic's do not
      const named = loc.length && !msg.includes(String(loc[loc.length - 1]));
      return named ? `${loc.join('.')}: ${msg}${d.input !== undefined && typeof d.input !== 'object' ? ` (got ${JSON.stringify(d.input)})` : ''}` : msg;
    });
    return { message: lines.join('\n'), fields };
  }
  return { message: JSON.stringify(detail), fields: [] };
}

/** The token: from `?token=` (then kept for this tab), the tab's storage, or the start-up cookie. */
export function findToken() {
  const url = new URL(window.location.href);
  const fromUrl = url.searchParams.get('token');
  if (fromUrl) {
    sessionStorage.setItem(TOKEN_KEY, fromUrl);
    url.searchParams.delete('token');   // keep it out of bookmarks, screenshots and the Referer
    history.replaceState(null, '', url.pathname + url.search + url.hash);
    return fromUrl;
  }
  const stored = sessionStorage.getItem(TOKEN_KEY);
  if (stored) return stored;
  const m = document.cookie.match(/(?:^|;\s*)armlab_token=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : null;
}

export class Api {
  /** @param {string|null} token */
  constructor(token) {
    this.setToken(token);
  }

  /** Use this token for REST, WebSockets and the 3D view (its relay reads the same-site cookie). */
  setToken(token) {
    this.token = token;
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    this.socketCookie();
  }

  /**
   * WebSockets authenticate with the same-site cookie, never a token in the URL (URLs end up in
   * access logs, history and Referer headers). Called before every socket opens, so this tab's
   * token is the one sent even when another tab has set a different one since.
   */
  socketCookie() {
    if (this.token) document.cookie = `${TOKEN_KEY}=${encodeURIComponent(this.token)}; path=/; SameSite=Strict`;
  }

  /** `ws(s)://host/path?query` for a WebSocket of this server (no token: see socketCookie). */
  socketUrl(path, query) {
    this.socketCookie();
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    return `${proto}//${location.host}${withQuery(path, query)}`;
  }

  /** @returns {Record<string,string>} */
  headers(extra = {}) {
    return this.token ? { Authorization: `Bearer ${this.token}`, ...extra } : { ...extra };
  }

  /**
   * One REST call; resolves to the parsed JSON (or null for 204), rejects with ApiError.
   * @param {string} method @param {string} path @param {any} [body]
   * @param {{query?: Record<string, any>, signal?: AbortSignal}} [opts]
   */
  async request(method, path, body, opts = {}) {
    const url = withQuery(path, opts.query);
    let res;
    try {
      res = await fetch(url, {
        method,
        headers: this.headers(body !== undefined ? { 'Content-Type': 'application/json' } : {}),
        body: body !== undefined ? JSON.stringify(body) : undefined,
        signal: opts.signal,
      });
    } catch (e) {
      if (e.name === 'AbortError') throw e;
      throw new ApiError(0, `the lab server did not answer (${e.message}); is armlab serve running?`);
    }
    return parse(res);
  }

  get(path, query, opts = {}) { return this.request('GET', path, undefined, { ...opts, query }); }
  post(path, body, opts) { return this.request('POST', path, body, opts); }
  put(path, body, opts) { return this.request('PUT', path, body, opts); }
  del(path, opts) { return this.request('DELETE', path, undefined, opts); }

  /**
   * The telemetry stream of a live experiment or the replay of a session.
   * @param {{experiment?: string, session?: string, decimate?: number, channels?: string[], speed?: number}} params
   * @param {StreamHandlers} handlers
   */
  stream(params, handlers) {
    const q = { ...params };
    if (params.channels) q.channels = params.channels.join(',');
    return new TelemetryStream(this.socketUrl('/ws/telemetry', q), handlers);
  }

  /**
   * Download a file with progress; resolves to {blob, filename}.
   * @param {string} path @param {{query?: object, onProgress?: (received: number, total: number|null) => void, signal?: AbortSignal}} opts
   */
  async download(path, opts = {}) {
    let res;
    try {
      res = await fetch(withQuery(path, opts.query), { headers: this.headers(), signal: opts.signal });
    } catch (e) {
      throw new ApiError(0, `the lab server did not answer (${e.message})`);
    }
    if (!res.ok) await parse(res);
    const total = Number(res.headers.get('Content-Length')) || null;
    const cd = res.headers.get('Content-Disposition') || '';
    const filename = (cd.match(/filename="?([^";]+)"?/) || [])[1] || 'download';
    const reader = res.body.getReader();
    const parts = [];
    let received = 0;
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      parts.push(value);
      received += value.length;
      opts.onProgress?.(received, total);
    }
    return { blob: new Blob(parts, { type: res.headers.get('Content-Type') || 'application/octet-stream' }), filename };
  }

  /**
   * POST multipart form data with upload progress (XMLHttpRequest: fetch has no upload progress).
   * @param {string} path @param {FormData} form @param {{onProgress?: (sent: number, total: number) => void}} opts
   */
  upload(path, form, opts = {}) {
    return new Promise((resolve, reject) => {
      const xhr = new XMLHttpRequest();
      xhr.open('POST', path);
      if (this.token) xhr.setRequestHeader('Authorization', `Bearer ${this.token}`);
      xhr.upload.onprogress = (e) => opts.onProgress?.(e.loaded, e.total);
      xhr.onerror = () => reject(new ApiError(0, 'the lab server did not answer the upload'));
      xhr.onload = () => {
        let body = null;
        try { body = xhr.responseText ? JSON.parse(xhr.responseText) : null; } catch { /* not JSON */ }
        if (xhr.status >= 200 && xhr.status < 300) resolve(body);
        else {
          const { message, fields } = describeDetail(body?.detail ?? xhr.statusText);
          reject(new ApiError(xhr.status, message || `HTTP ${xhr.status}`, fields));
        }
      };
      xhr.send(form);
    });
  }
}

/**
 * @typedef {object} StreamHandlers
 * @property {(m: any) => void} [hello]
 * @property {(m: any) => void} [telemetry]
 * @property {(m: any) => void} [event]
 * @property {(m: any) => void} [replay]
 * @property {(m: any) => void} [end]
 * @property {(detail: string) => void} [error]
 * @property {(code: number, reason: string) => void} [close]
 */

export class TelemetryStream {
  /** @param {string} url @param {StreamHandlers} handlers */
  constructor(url, handlers) {
    this.handlers = handlers;
    this.lastSeq = 0;
    this.lostMessages = 0;
    this.closed = false;
    this.queue = [];
    this.ws = new WebSocket(url);
    this.ws.onopen = () => { for (const m of this.queue) this.ws.send(m); this.queue = []; };
    this.ws.onmessage = (ev) => this._message(JSON.parse(ev.data));
    this.ws.onclose = (ev) => {
      this.closed = true;
      if (ev.code === 1008) handlers.error?.('the server refused the telemetry stream: missing or invalid token');
      handlers.close?.(ev.code, ev.reason);
    };
  }

  _message(m) {
    const h = this.handlers;
    switch (m.type) {
      case 'telemetry':
        if (this.lastSeq && m.seq > this.lastSeq + 1) this.lostMessages += m.seq - this.lastSeq - 1;
        this.lastSeq = m.seq;
        h.telemetry?.(m);
        break;
      case 'error': h.error?.(m.detail ?? m.msg); break;
      default: h[m.type]?.(m);
    }
  }

  /** Replay control: {speed}, {pause}, {seek} (queued until the socket is open). */
  send(obj) {
    if (this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(obj));
    else if (this.ws.readyState === WebSocket.CONNECTING) this.queue.push(JSON.stringify(obj));
  }

  close() {
    this.closed = true;
    this.ws.onclose = null;
    this.ws.close();
  }
}

function withQuery(path, query) {
  if (!query) return path;
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(query)) if (v !== undefined && v !== null && v !== '') q.set(k, String(v));
  const s = q.toString();
  return s ? `${path}${path.includes('?') ? '&' : '?'}${s}` : path;
}

async function parse(res) {
  if (res.status === 204) return null;
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch { body = null; }
  if (res.ok) return body;
  const { message, fields } = describeDetail(body?.detail ?? (text || res.statusText));
  throw new ApiError(res.status, message || `HTTP ${res.status}`, fields);
}

// ---------------------------------------------------------------- analysis (issue 8)
// Thin wrappers over the analysis routes, so the pages name what they ask for.
// Each resolves to the server's JSON and rejects with ApiError in the server's words.

/** Start analysing a session (live or imported) → the job {id, state, progress, message}. @param {Api} api @param {string} sessionId */
export function startAnalysis(api, sessionId, effects) {
  return api.post(`/api/sessions/${sessionId}/analysis`, effects ? { effects } : undefined);   // effects: a §3.2 file's text
}

/** A job's progress, and its result (spec §3 JSON) once done. @param {Api} api @param {string} jobId */
export function analysisJob(api, jobId) { return api.get(`/api/analysis/${jobId}`); }

/** A finished job's curves: measured, nominal and final model, residual spectrum and correlations. */
export function analysisSeries(api, jobId, points = 3000) { return api.get(`/api/analysis/${jobId}/series`, { points }); }

/**
 * The model with exactly these effects on the session (the effect switches): fit, failures, curves.
 * @param {Api} api @param {string} sessionId @param {{effect: string, params: object}[]} effects @param {AbortSignal} [signal]
 */
export function simulateEffects(api, sessionId, effects, signal, userEffects) {
  return api.post(`/api/sessions/${sessionId}/simulate`, withUser({ effects }, effects, userEffects), { signal });
}

/** Draw that model as the 3D view's translucent ghost while the session is followed. */
export function setGhost(api, sessionId, effects, userEffects) {
  return api.post(`/api/sessions/${sessionId}/ghost`, withUser({ effects }, effects, userEffects));
}

/** The body with the user effects' file (spec §3.2) when a user: effect is switched on. */
function withUser(body, effects, userEffects) {
  return userEffects && effects.some((e) => e.effect.startsWith('user:')) ? { ...body, user_effects: userEffects } : body;
}

/** The live model monitor of a running experiment. */
export function modelMonitor(api, experimentId) { return api.get(`/api/experiments/${experimentId}/monitor`); }

/** Guided experiments for a rig: which run exposes which effect. */
export function guidedProgrammes(api, rig) { return api.get('/api/guided', { rig }); }

/**
 * Start a guided experiment (operator): {rig, effect | programme, driver, driver_options, controller?, time_scale?}.
 * @param {Api} api @param {object} body
 */
export function startProgramme(api, body) { return api.post('/api/programmes', body); }

/** A guided experiment's progress and, once it has ended, its analysis job. */
export function programmeStatus(api, experimentId) { return api.get(`/api/programmes/${experimentId}`); }

/** The thesis's measured mode shapes against the model's (one table, or all 14). */
export function modeShapes(api, table, rig) { return api.get('/api/modeshapes', { table, rig }); }

// ---- identification and rig versions (the characterise page; docs/identify.md, "REST")

/**
 * Identify the rig from a recorded or imported session.
 * @param {Api} api @param {string} sessionId
 * @param {{method?: string, hub?: string, structure?: string, max_modes?: number, t0?: number, t1?: number}} [body]
 */
export function identifySession(api, sessionId, body = {}) {
  return api.post(`/api/identify/sessions/${encodeURIComponent(sessionId)}`, body);
}

/** The thesis's 25-trial mode-shape tables against a rig's model. @param {Api} api @param {string} [rig] */
export function thesisShapes(api, rig) {
  return api.get('/api/identify/thesis-shapes', { rig });
}

/** `{name, current, versions}` of a rig, newest first. @param {Api} api @param {string} name */
export function rigVersions(api, name) {
  return api.get(`/api/rig-versions/${encodeURIComponent(name)}`);
}

/** One stored version: metadata and `toml`. @param {Api} api @param {string} name @param {string} digest */
export function rigVersion(api, name, digest) {
  return api.get(`/api/rig-versions/${encodeURIComponent(name)}/${encodeURIComponent(digest)}`);
}

/**
 * Accept corrections into a new rig version (operator): 201 with the TOML and a unified `diff`.
 * @param {Api} api @param {string} name
 * @param {{updates: Record<string, number|string>, session_id?: string, base_digest?: string, note?: string}} body
 */
export function acceptRigVersion(api, name, body) {
  return api.post(`/api/rig-versions/${encodeURIComponent(name)}`, body);
}
