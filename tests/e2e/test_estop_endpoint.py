"""The dashboard's E-stop goes to the dedicated endpoint (its own thread and port in the web
process, not the event loop) in a single request: no CORS preflight at the moment it is fired
(the page warmed the preflight cache when it learned the endpoint), no POST /api/estop."""

from __future__ import annotations

import pytest

from e2ehelp import OPERATOR, wait_until

pytestmark = pytest.mark.browser


def test_estop_button_reaches_the_dedicated_endpoint_in_one_request(server, page):
    port = server.ok("GET", "/api/status")["estop_endpoint"]["port"]
    exp = server.ok("POST", "/api/experiments", json={"rig": "flexarm-default", "controller": "pd"})
    seen: list[tuple[str, str]] = []
    finished: list[tuple[str, str]] = []
    page.on("request", lambda r: seen.append((r.method, r.url)))
    page.on("requestfinished", lambda r: finished.append((r.method, r.url)))
    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#exp-state[data-state=running]")
    endpoint = f"http://127.0.0.1:{port}/estop"
    # the warm-up GET has been answered (its preflight, before it, is then in the preflight cache).
    # Not "networkidle": the live page polls the server every second and never goes quiet for 500 ms.
    wait_until(lambda: ("GET", endpoint) in finished, timeout=30, what="the page's warm-up GET of the E-stop endpoint")
    wait_until(lambda: server.ok("GET", "/api/status")["estop_endpoint"]["requests"].get("GET"),
               what="the warm-up GET to reach the endpoint")
    counts = server.ok("GET", "/api/status")["estop_endpoint"]["requests"]
    assert counts.get("OPTIONS", 0) >= 1          # the warm-up's preflight
    before = len(seen)
    page.click("#estop")
    page.wait_for_selector("#exp-state[data-reason=estop]")
    fired = [(m, u) for m, u in seen[before:] if u.startswith(f"http://127.0.0.1:{port}") or "/api/estop" in u]
    assert fired == [("POST", endpoint)], fired
    after = server.ok("GET", "/api/status")["estop_endpoint"]["requests"]
    # one request reached the endpoint for the E-stop: the POST, without a new preflight
    assert after.get("POST", 0) == counts.get("POST", 0) + 1 and after.get("OPTIONS", 0) == counts["OPTIONS"]
    assert server.ok("GET", f"/api/experiments/{exp['id']}")["end_reason"] == "estop"
    wait_until(lambda: server.ok("GET", "/api/status")["estop"]["latched"], what="the latch")
