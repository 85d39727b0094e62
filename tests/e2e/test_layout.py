"""Layouts at the two screens the lab has (issue 16): 1280×800 and 1920×1080.

On every page, nothing is wider than the window (no sideways scrolling of the page) and nothing sticks
out of its own box unless that box scrolls (a wide table in a scrolling container is fine; one cut off, or
drawn over its neighbour, is not).
"""

from __future__ import annotations

import pytest

from e2ehelp import shot, wait_until

pytestmark = pytest.mark.browser

SIZES = [(1280, 800), (1920, 1080)]

# every visible element whose box reaches past its parent's right edge, where the parent neither scrolls
# nor is the page itself; 1 px of rounding allowed
OVERFLOW = """() => {
  const out = [];
  const doc = document.documentElement;
  if (doc.scrollWidth > window.innerWidth + 1) out.push(`page ${doc.scrollWidth} px wide in ${window.innerWidth}`);
  for (const el of document.querySelectorAll('body *')) {
    const r = el.getBoundingClientRect();
    if (!r.width || !r.height || el.closest('[hidden]') || getComputedStyle(el).position === 'fixed') continue;
    const p = el.parentElement;
    if (!p || p === document.body) continue;
    const cs = getComputedStyle(p);
    if (['auto', 'scroll'].includes(cs.overflowX) || p.closest('.view3d, iframe, .uplot')) continue;
    const pr = p.getBoundingClientRect();
    if (r.right > pr.right + 1 && r.left < pr.right) {
      const name = (e) => e.tagName.toLowerCase() + (e.id ? '#' + e.id : '') +
        (typeof e.className === 'string' && e.className ? '.' + e.className.split(' ')[0] : '');
      out.push(`${name(el)} in ${name(p)}: right ${Math.round(r.right)} > ${Math.round(pr.right)}`);
    }
  }
  return out.slice(0, 12);
}"""


def settle(page):
    page.wait_for_function("document.readyState === 'complete'")
    page.wait_for_timeout(0)


@pytest.fixture(scope="module")
def session_id(server):
    sid = server.record("lqr", theta=0.4, duration=0.5, run_s=2.0)
    job = server.ok("POST", f"/api/sessions/{sid}/analysis")["id"]
    wait_until(lambda: server.ok("GET", f"/api/analysis/{job}")["state"] in ("done", "failed"), timeout=300,
               every=0.5, what="the session's analysis")
    return sid


def analysed(page) -> bool:
    return page.evaluate("!!(window.armlab.analysis && window.armlab.analysis.snapshot().fit != null)")


@pytest.mark.parametrize("width, height", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_pages_fit_the_lab_screens(server, page, session_id, width, height):
    page.set_viewport_size({"width": width, "height": height})
    pages = {
        "live": ("/#/live", "#exp-state"),
        "sessions": ("/#/sessions", f"[data-session='{session_id}'], a[href*='{session_id}']"),
        "characterise": ("/#/characterise", "#thesis-points"),
        "replay": (f"/#/replay/{session_id}", "canvas"),
    }
    found = {}
    for name, (path, ready) in pages.items():
        page.goto(server.url(path))
        page.locator(ready).first.wait_for(timeout=30000)
        settle(page)
        found[name] = page.evaluate(OVERFLOW)
        if found[name]:
            shot(page, f"layout-{name}-{width}x{height}")
    page.goto(server.url(f"/#/analysis/{session_id}"))
    wait_until(lambda: analysed(page), timeout=120, what="the stored analysis drawn")
    settle(page)
    found["analysis"] = page.evaluate(OVERFLOW)
    if found["analysis"]:
        shot(page, f"layout-analysis-{width}x{height}")
    assert not any(found.values()), found
    # the check sees what it is for: a box too wide for a panel that does not scroll
    page.evaluate("""() => { const d = document.createElement('div'); d.id = 'too-wide';
        d.style.width = '3000px'; d.style.height = '10px';
        document.querySelector('.panel').append(d); }""")
    assert any("too-wide" in line for line in page.evaluate(OVERFLOW))
