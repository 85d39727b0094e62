// A small hash router: `#/live`, `#/sessions`, `#/replay/<id>`, `#/compare/<a>/<b>` …
// A route names an ES module (one per view) that exports
//   title: string
//   mount(el: HTMLElement, ctx: AppContext, params: string[], query: URLSearchParams) -> {unmount(): void} | void
// Views are imported on first use, so a page that is never opened costs nothing.

/**
 * @typedef {object} Route
 * @property {RegExp} pattern   matched against the hash path ("/replay/abc"); groups become params
 * @property {string} module    path of the view module, relative to this file
 * @property {string} [nav]     the nav entry it belongs to
 */

export class Router {
  /**
   * @param {HTMLElement} outlet where views are mounted
   * @param {Route[]} routes
   * @param {any} ctx passed to every view
   * @param {string} fallback hash path for unknown routes
   */
  constructor(outlet, routes, ctx, fallback = '/live') {
    this.outlet = outlet;
    this.routes = routes;
    this.ctx = ctx;
    this.fallback = fallback;
    this.current = null;
    this.onchange = null;
    this._seq = 0;
  }

  start() {
    window.addEventListener('hashchange', () => this.resolve());
    return this.resolve();
  }

  /** @param {string} path e.g. "/replay/abc" */
  go(path) {
    if (location.hash === `#${path}`) return this.resolve();
    location.hash = path;
    return undefined;
  }

  async resolve() {
    const raw = location.hash.replace(/^#/, '') || this.fallback;
    const [path, qs] = raw.split('?');
    let route = null;
    let params = [];
    for (const r of this.routes) {
      const m = path.match(r.pattern);
      if (m) { route = r; params = m.slice(1).map(decodeURIComponent); break; }
    }
    if (!route) { this.go(this.fallback); return; }
    const seq = ++this._seq;
    const mod = await import(route.module);
    if (seq !== this._seq) return;              // another navigation won meanwhile
    this.current?.unmount?.();
    this.outlet.replaceChildren();
    document.title = `${mod.title} · armlab`;
    this.current = mod.mount(this.outlet, this.ctx, params, new URLSearchParams(qs || '')) || null;
    this.onchange?.(route);
    // after a navigation, start reading at the new page; on first load, Tab reaches the E-stop first
    if (this._shown) this.outlet.focus({ preventScroll: true });
    this._shown = true;
  }
}
