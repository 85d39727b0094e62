"""Helpers of the browser tests (tokens, screenshots, waiting), imported by the tests and conftest.

A module of its own (like ``tests/server/srvhelp.py``): ``from conftest import …`` would pick up
whichever test folder's ``conftest`` Python imported first.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "artifacts" / "e2e"
OPERATOR, VIEWER = "operator-token-e2e", "viewer-token-e2e"


def shot(page, name: str, full_page: bool = True) -> Path:
    """Save a screenshot under artifacts/e2e/ (the viser notice about software WebGL is closed first)."""
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=full_page)
    return path


def dismiss_webgl_notice(page) -> None:
    """Headless Chromium renders WebGL in software; viser says so in a notice over the scene."""
    frame = page.frame_locator("iframe.view3d-frame")
    try:
        frame.locator(".mantine-Notification-closeButton, button[aria-label='Close']").first.click(timeout=3000)
    except Exception:
        pass


def chart_stats(page) -> list[dict]:
    return json.loads(page.evaluate("JSON.stringify(window.armlab.live.charts.stats())"))


def wait_until(fn, timeout: float = 10.0, every: float = 0.1, what: str = "condition"):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")
