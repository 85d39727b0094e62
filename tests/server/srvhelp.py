"""Helpers of the server tests (tokens, settings, starting experiments)."""

from __future__ import annotations

import importlib
import json
import os
import time

import pytest


def need(module: str, install: str):
    """Import ``module`` or skip with what to install (fail instead when CI=true)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        msg = f"{module} is not installed: pip install {install}"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)


OPERATOR, VIEWER = "operator-token-for-tests", "viewer-token-for-tests"
OP = {"Authorization": f"Bearer {OPERATOR}"}
VI = {"Authorization": f"Bearer {VIEWER}"}


WATCHDOG_CYCLES = 100


def make_settings(data_dir, **kw):
    from server.settings import Settings

    kw.setdefault("record_sessions", True)
    # 100 cycles (100 ms) rather than the default 3: the emulator stands in for a drive with its own CPU, but
    # here it shares this VM's two vCPUs with the loop, and the host takes them away for milliseconds at a time.
    # Measured with a SCHED_FIFO thread waking every 1 ms (nothing of ours involved): with one core kept busy,
    # p99 1.1 ms late, max 6.6 ms in 10 s; with a niced test suite beside it, p999 70 ms, max 80 ms, while the
    # kernel counted 3-4 % steal. No priority inside the guest survives that, so a 5-cycle watchdog here trips
    # on the host, not on the emulator. The watchdog's own edge is tested with a fake clock (test_server_loop).
    kw.setdefault("loop", {"watchdog_cycles": WATCHDOG_CYCLES})
    return Settings(operator_token=OPERATOR, viewer_token=VIEWER, data_dir=data_dir, **kw)


def controllers():
    """The controllers package (make_controller, controller_names, trajectories)."""
    return importlib.import_module("controllers")


def start(client, rig="flexarm-default", driver="sim", controller=None, **body):
    controller = controller or ("pd" if rig.startswith("flexarm") else "pid")
    r = client.post("/api/experiments", json={"rig": rig, "driver": driver, "controller": controller, **body},
                    headers=OP)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def stop_all(client):
    client.post("/api/estop/reset", headers=OP)
    for e in client.get("/api/experiments", headers=OP).json():
        if e["state"] in ("starting", "running"):
            client.post(f"/api/experiments/{e['id']}/stop", headers=OP)


def telemetry_until(ws, pred, limit=2000):
    """Receive messages until pred(message) is true; returns all messages."""
    out = []
    for _ in range(limit):
        m = json.loads(ws.receive_text())
        out.append(m)
        if pred(m):
            return out
    raise AssertionError(f"condition not met in {limit} messages; last: {out[-1] if out else None}")


def wait_until(fn, timeout: float = 20.0, every: float = 0.05, what: str = "condition"):
    """Call fn until it returns something truthy (returned); an AssertionError naming `what` after timeout s."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")


def tweaked_gains(gains: dict, factor: float = 1.1) -> tuple[dict, str]:
    """A partial gains update for ``PUT …/gains``: the controller's first settable matrix or
    scalar (``kp`` of PD/PID laws, ``K`` of LQR) scaled by ``factor``; and that key."""
    import numpy as np

    for key in ("kp", "K"):
        if key in gains:
            return {key: (np.asarray(gains[key], dtype=float) * factor).tolist()}, key
    raise AssertionError(f"no settable gain among {sorted(gains)}")
