"""The web process may stall; the loop, the recording and the E-stop do not wait for it.

Each test blocks the web process's asyncio thread on purpose (through the
TestClient's portal, which runs a function on that thread) and checks what
must go on regardless: the lag probe sees the block, the recording keeps
every cycle, the dedicated E-stop endpoint stops the loop.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import threading
import time

import numpy as np
import pytest

from drivers import telemetry
from drivers.registry import make_driver
from plant.rig import load_rig
from server import ring as rb
from server.lag import LoopLagProbe
from server.loop import FakeClock, LoopRunner
from server.process import rb_reason
from srvhelp import OPERATOR, OP, VI, VIEWER, controllers, make_settings, need, start

ARM = load_rig("flexarm-default")


def _wait(pred, timeout, what):
    """Wait for an event another thread or process produces (pred polled; the timeout only bounds a failure)."""
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _spin(seconds: float) -> float:
    """Hold the calling thread busy in Python (CPU-bound, as a heavy handler would); returns the time held."""
    t0 = time.monotonic()
    x = 0
    while time.monotonic() - t0 < seconds:
        x += sum(range(200))
    return time.monotonic() - t0


# --------------------------------------------------------------------------- lag probe
def test_lag_probe_measures_a_block_of_the_event_loop():
    async def main():
        probe = LoopLagProbe(interval=0.01, window_s=30.0).start()
        before = probe.rounds
        while probe.rounds < before + 5:           # a few undisturbed rounds
            await asyncio.sleep(0.01)
        quiet = probe.stats()
        held = _spin(0.3)                           # block the loop: the pending round runs ≥ 0.3 s late
        n = probe.rounds
        while probe.rounds <= n + 1:
            await asyncio.sleep(0)
        probe.stop()
        return quiet, held, probe.stats()

    quiet, held, after = asyncio.run(main())
    assert quiet["loop_lag_rounds"] >= 5
    # the blocked round is late by the block less the part of the 10 ms interval already waited
    assert held * 1e3 - 10.0 <= after["loop_lag_max_ms"] <= held * 1e3 + 250.0
    assert after["loop_lag_p99_ms"] <= after["loop_lag_max_ms"]


def test_lag_probe_rejects_a_bad_interval():
    with pytest.raises(ValueError, match="interval"):
        LoopLagProbe(interval=0.0)


def test_status_reports_the_loop_lag_and_the_estop_endpoint(client):
    held = client.portal.call(_spin, 0.4)           # runs on the app's event-loop thread
    status = None
    for _ in range(50):                             # the overdue probe round runs once the loop is free
        status = client.get("/api/status", headers=VI).json()
        if (status["web"]["loop_lag_max_ms"] or 0) >= held * 1e3 - 10.0:
            break
    web = status["web"]
    assert web["loop_lag_max_ms"] >= held * 1e3 - 10.0, web
    assert 0 <= web["loop_lag_p99_ms"] <= web["loop_lag_max_ms"]
    ep = status["estop_endpoint"]
    assert ep["path"] == "/estop" and ep["method"] == "POST" and 0 < ep["port"] < 65536


# --------------------------------------------------------------------------- E-stop flag in the loop
def test_estop_flag_zeroes_the_torque_on_the_next_cycle():
    ring = rb.TickRing.create(len(telemetry.names(ARM.kind)), 4096)
    try:
        ctl = controllers().make_controller("pd", ARM)
        driver = make_driver("sim", ARM, {"seed": 3}).open()
        clock = FakeClock()
        r = LoopRunner(driver, ctl, ARM.sampling.period, clock, rig=ARM, ring=ring, setpoint=np.array([0.5]))
        for _ in range(200):                        # a step to 0.5 rad: the PD law drives the hub
            assert r.run_once()
            clock.sleep_until(r.deadline)
        seq = ring.request_estop()                  # between two cycles, as from another thread
        assert ring.ints[rb.I_ESTOP] == 1 and ring.floats[rb.F_ESTOP_AT] > 0
        assert not r.run_once()
        assert r.stop_reason == "estop"
        rows = ring.latest(ring.write_seq)
        tau = rows[:, telemetry.index(ARM.kind)["torque"]]
        assert np.all(tau[:seq] != 0.0)             # the PD law was pushing until the flag
        assert len(rows) == seq + 1 and tau[seq] == 0.0 and rows[seq, 1] == seq
        driver.close()
    finally:
        ring.close()
        ring.unlink()


# --------------------------------------------------------------------------- served: stall, E-stop
@pytest.fixture
def app_client(tmp_path):
    need("sqlalchemy", "sqlalchemy")
    from fastapi.testclient import TestClient

    from server.app import create_app

    # a loop process spawned on a loaded 2-core machine may need more than the default 20 s to import
    app = create_app(make_settings(tmp_path / "data", loop={"watchdog_cycles": 5, "start_timeout_s": 300}),
                     controllers=controllers())
    with TestClient(app) as c:
        yield c


def _session(client, sid, timeout=60.0):
    box = {}

    def closed():
        box["info"] = client.get(f"/api/sessions/{sid}", headers=VI).json()
        return box["info"]["end_reason"] is not None

    _wait(closed, timeout, f"session {sid} to close")
    return box["info"]


def _exp(client, eid):
    return client.app.state.manager.get(eid)


def test_recording_keeps_every_cycle_through_a_10_s_stall_of_the_event_loop(app_client):
    c = app_client
    eid = start(c)
    exp = _exp(c, eid)
    sid = exp.session_id
    rec = next(x for x in exp.consumers if type(x).__name__ == "SessionRecording")
    _wait(lambda: rec.recorder.stats.appended > 200, 30, "the first recorded ticks")
    seq0 = exp.ring.write_seq
    held = c.portal.call(_spin, 10.0)               # the event loop is busy for 10 s
    seq1 = exp.ring.write_seq
    assert held >= 10.0
    # the loop ran meanwhile, and the recorder took its rows while the event loop was held
    assert seq1 - seq0 > 2000
    c.post(f"/api/experiments/{eid}/stop", headers=OP)
    info = _session(c, sid)
    assert info["end_reason"] == "stopped"
    assert info["gaps"] == [] and info["samples_lost"] == 0, info["gaps"]
    names, data = c.app.state.store.read_samples(sid)
    cyc = data[:, names.index("cycle")]
    assert cyc[0] == 0 and np.all(np.diff(cyc) == 1)                     # every cycle, in order, once
    assert len(cyc) == info["n_samples"] == int(cyc[-1]) + 1 >= seq1
    st = rec.recorder.stats
    assert st.dropped == 0 and st.missing_upstream == 0 and st.appended == len(cyc)


def _post_estop(port, token, origin=None):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    headers = {"Authorization": f"Bearer {token}", "Content-Length": "0"}
    if origin:
        headers["Origin"] = origin
    conn.request("POST", "/estop", headers=headers)
    r = conn.getresponse()
    body = json.loads(r.read() or b"{}")
    out = (r.status, dict(r.getheaders()), body)
    conn.close()
    return out


def test_estop_endpoint_stops_the_loop_while_the_event_loop_is_blocked(app_client):
    c = app_client
    port = c.get("/api/status", headers=VI).json()["estop_endpoint"]["port"]
    eid = start(c)
    exp = _exp(c, eid)
    sid, ring = exp.session_id, exp.ring
    _wait(lambda: ring.write_seq > 300, 30, "the loop's first ticks")

    blocked, release = threading.Event(), threading.Event()

    def block():                                    # on the event-loop thread, until the test releases it
        blocked.set()
        release.wait(60)

    holder = threading.Thread(target=c.portal.call, args=(block,), daemon=True)
    holder.start()
    try:
        assert blocked.wait(30)
        code, _, body = _post_estop(port, VIEWER)
        assert code == 403 and "operator" in body["detail"]
        code, _, body = _post_estop(port, "wrong-token-123")
        assert code == 401
        code, _, body = _post_estop(port, OPERATOR)
        assert code == 200 and body["flagged"] == [eid]
        seq = body["seq"][eid]
        # the loop stops on its own (reason estop in the ring header), the event loop still held
        _wait(lambda: ring.ints[rb.I_STATE] == rb.STATES.index("stopped")
              and ring.ints[rb.I_REASON] == rb_reason("estop"), 30, "the loop to stop with reason estop")
        assert not release.is_set() and holder.is_alive()
        last = int(ring.ints[rb.I_CYCLES])
    finally:
        release.set()
        holder.join(30)
    info = _session(c, sid)
    assert info["end_reason"] == "estop"
    names, data = c.app.state.store.read_samples(sid)
    cyc, tau = data[:, names.index("cycle")], data[:, names.index("torque")]
    # the stop cycle is the one in progress when the flag was set (seq) or the next; it wrote zero
    assert seq <= cyc[-1] <= seq + 1 and tau[-1] == 0.0 and len(cyc) == last
    assert np.all(np.diff(cyc) == 1)
    # the event loop latched once it was free
    _wait(lambda: c.get("/api/status", headers=VI).json()["estop"]["latched"], 30, "the latch")
    assert c.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "pd"},
                  headers=OP).status_code == 409
    assert c.post("/api/estop/reset", headers=OP).status_code == 200


def test_estop_endpoint_answers_the_dashboards_cors_preflight(app_client):
    c = app_client
    port = c.app.state.estop_server.port
    web_port = c.app.state.settings.port

    def preflight(origin):
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("OPTIONS", "/estop", headers={"Origin": origin, "Access-Control-Request-Method": "POST",
                                                   "Access-Control-Request-Headers": "authorization"})
        r = conn.getresponse()
        r.read()
        conn.close()
        return r.status, {k.lower(): v for k, v in r.getheaders()}

    ok, h = preflight(f"http://127.0.0.1:{web_port}")
    assert ok == 200 and h["access-control-allow-origin"] == f"http://127.0.0.1:{web_port}"
    assert "POST" in h["access-control-allow-methods"] and "authorization" in h["access-control-allow-headers"].lower()
    bad, h = preflight("http://evil.example:1234")
    assert bad == 403 and "access-control-allow-origin" not in h
    # nothing runs: the request is answered, nothing is flagged, and the latch follows
    code, headers, body = _post_estop(port, OPERATOR, origin=f"http://localhost:{web_port}")
    assert code == 200 and body["flagged"] == []
    assert headers.get("Access-Control-Allow-Origin") == f"http://localhost:{web_port}"
    _wait(lambda: c.get("/api/status", headers=VI).json()["estop"]["latched"], 30, "the latch")
    c.post("/api/estop/reset", headers=OP)


def test_status_shows_what_the_recording_took_and_lost(app_client):
    c = app_client
    eid = start(c)
    try:
        rec = None
        for _ in range(200):
            e = next(x for x in c.get("/api/status", headers=VI).json()["experiments"] if x["id"] == eid)
            rec = e["recording"]
            if rec["appended"] > 100:
                break
        assert rec["session_id"] == _exp(c, eid).session_id and rec["appended"] > 100
        assert rec["lost"] == 0 and rec["gaps"] == 0 and rec["behind_samples"] >= 0
    finally:
        c.post(f"/api/experiments/{eid}/stop", headers=OP)
