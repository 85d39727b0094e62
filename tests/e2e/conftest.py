"""Fixtures of the browser tests: a real lab server (``armlab serve`` in a subprocess: uvicorn on
127.0.0.1, a free port, the ``sim`` driver, its own data folder and viser port) and Debian's
Chromium driven headless by Playwright.

Without ``/usr/bin/chromium`` the tests skip and say what to install; with ``CI=true`` they fail.
Screenshots go to ``artifacts/e2e/`` (gitignored); the server's log to ``artifacts/e2e/server.log``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from e2ehelp import ARTIFACTS, OPERATOR, VIEWER, shot  # noqa: F401 (tests import them from e2ehelp)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
REPO = Path(__file__).resolve().parents[2]


def _unavailable(msg: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(msg)
    pytest.skip(msg)


def need_browser() -> None:
    if not Path(CHROMIUM).exists():
        _unavailable(f"Chromium is not installed at {CHROMIUM}: apt-get install chromium")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        _unavailable("the playwright Python package is not installed: pip install playwright")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LabServer:
    """A running ``armlab serve`` and a small REST client for checking what the page did."""

    def __init__(self, base: str):
        import httpx

        self.base = base
        self.http = httpx.Client(base_url=base, timeout=30)

    def url(self, path: str = "/", token: str | None = OPERATOR) -> str:
        """``path`` may carry a page hash (``/#/sessions``): the token goes before it."""
        path, _, frag = path.partition("#")
        q = f"{'&' if '?' in path else '?'}token={token}" if token else ""
        return f"{self.base}{path}{q}" + (f"#{frag}" if frag else "")

    def rest(self, method: str, path: str, token: str = OPERATOR, **kw):
        return self.http.request(method, path, headers={"Authorization": f"Bearer {token}"}, **kw)

    def ok(self, method: str, path: str, **kw):
        r = self.rest(method, path, **kw)
        assert r.status_code < 300, f"{method} {path}: {r.status_code} {r.text}"
        return r.json() if r.content else None

    def view3d(self) -> dict:
        return self.ok("GET", "/api/view3d")

    def stop_all(self) -> None:
        self.rest("POST", "/api/estop/reset")
        for e in self.ok("GET", "/api/experiments"):
            if e["state"] in ("starting", "running"):
                self.rest("POST", f"/api/experiments/{e['id']}/stop")

    def record(self, controller: str = "lqr", theta: float = 0.4, duration: float = 0.5, run_s: float = 3.0,
               rig: str = "flexarm-default") -> str:
        """Run an experiment with one setpoint move and stop it; returns its session id."""
        exp = self.ok("POST", "/api/experiments", json={"rig": rig, "driver": "sim", "controller": controller,
                                                        "driver_options": {"seed": 3}})
        time.sleep(0.6)
        self.ok("PUT", f"/api/experiments/{exp['id']}/setpoint", json={"theta": theta, "duration": duration})
        time.sleep(run_s)
        self.ok("POST", f"/api/experiments/{exp['id']}/stop")
        sid = exp["session_id"]
        deadline = time.monotonic() + 10
        while self.ok("GET", f"/api/sessions/{sid}")["end_reason"] is None:   # the recorder's last flush
            assert time.monotonic() < deadline, "the session was not closed"
            time.sleep(0.1)
        return sid


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    need_browser()
    pytest.importorskip("httpx")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    port, viser_port = free_port(), free_port()
    env = {**os.environ, "ARMLAB_OPERATOR_TOKEN": OPERATOR, "ARMLAB_VIEWER_TOKEN": VIEWER,
           "ARMLAB_DATA_DIR": str(tmp_path_factory.mktemp("labdata")), "ARMLAB_VISER_PORT": str(viser_port),
           "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))}
    env.pop("ARMLAB_DATABASE_URL", None)
    log = open(ARTIFACTS / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port), "--log-level", "warning"],
                            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    srv = LabServer(f"http://127.0.0.1:{port}")
    deadline = time.monotonic() + 180       # a shared 2-core VM under load starts it in 10-90 s
    while True:
        try:
            if srv.http.get("/api/health").status_code == 200:
                break
        except Exception:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            log.flush()
            pytest.fail(f"armlab serve did not come up: {(ARTIFACTS / 'server.log').read_text()[-2000:]}")
        time.sleep(0.2)
    yield srv
    srv.stop_all()
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


@pytest.fixture(scope="session")
def browser_context(tmp_path_factory):
    need_browser()
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    ctx = pw.chromium.launch_persistent_context(
        str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM, headless=True,
        args=CHROMIUM_ARGS, viewport={"width": 1440, "height": 1000}, accept_downloads=True)
    # generous: on the shared 2-core VM under load, the first GET /api/rigs took 40 s; a test that waits
    # for an event still ends as soon as it happens
    ctx.set_default_timeout(float(os.environ.get("ARMLAB_E2E_TIMEOUT_MS", "90000")))
    yield ctx
    ctx.close()
    pw.stop()


@pytest.fixture
def page(browser_context, server, request):
    """A fresh tab; uncaught page errors fail the test; a screenshot is kept when it fails."""
    pg = browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    yield pg
    if getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed:
        try:
            shot(pg, f"FAILED-{request.node.name}")
        except Exception:
            pass
    pg.close()
    server.stop_all()
    assert not errors, f"uncaught errors in the page: {errors}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
