"""Every experiment is recorded as a session; sessions replay on the telemetry WebSocket."""

from __future__ import annotations

import json
import time

import pytest

from srvhelp import OP, VI, VIEWER, WATCHDOG_CYCLES, controllers, make_settings, need, start, stop_all, telemetry_until, tweaked_gains

need("sqlalchemy", "sqlalchemy")


def wait_closed(client, sid, timeout=20.0):
    deadline = time.monotonic() + timeout
    while True:
        info = client.get(f"/api/sessions/{sid}", headers=VI).json()
        if info["end_reason"] is not None:
            return info
        assert time.monotonic() < deadline, "the session was not closed"
        time.sleep(0.05)


def test_experiment_is_recorded_with_events_and_end_reason(client):
    eid = start(client)
    try:
        exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
        sid = exp["session_id"]
        assert sid
        client.put(f"/api/experiments/{eid}/setpoint", json={"theta": 0.2}, headers=OP)
        gains, _ = tweaked_gains(client.get(f"/api/experiments/{eid}/gains", headers=VI).json()["gains"])
        assert client.put(f"/api/experiments/{eid}/gains", json={"gains": gains}, headers=OP).status_code == 200
        time.sleep(0.6)
    finally:
        stop_all(client)
    info = wait_closed(client, sid)
    assert info["end_reason"] == "stopped" and info["rig"] == "flexarm-default" and info["driver"] == "sim"
    assert info["controller"] == exp["controller"] and info["gains"] is not None
    assert "[rig]" in info.get("rig_toml", "[rig]")
    kinds = [e["kind"] for e in info["events"]]
    assert kinds[:2] == ["setpoint", "gains"] and kinds[-1] == "stopped"
    cycles = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert info["n_samples"] > 600 and info["channels"][:4] == ["t", "cycle", "period", "lateness"]
    # the last samples themselves (the whole session would come decimated to 2000 points, and its last
    # point is the last sample only when the step happens to land on it: a loaded machine records more)
    r = client.get(f"/api/sessions/{sid}/samples", params={"channels": "cycle,torque", "t0": info["t_last"] - 0.01},
                   headers=VI)
    assert r.json()["step"] == 1
    col = r.json()["columns"]
    assert col["torque"][-1] == 0.0 and cycles["state"] == "stopped"

    # the replay speaks the live format
    with client.websocket_connect(f"/ws/telemetry?session={sid}&speed=8&token={VIEWER}") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["type"] == "hello" and hello["replay"] is True
        msgs = telemetry_until(ws, lambda m: m["type"] == "end", limit=5000)
    n = sum(m["n"] for m in msgs if m["type"] == "telemetry")
    assert n == info["n_samples"]
    with client.websocket_connect(f"/ws/telemetry?session=nope&token={VIEWER}") as ws:
        assert json.loads(ws.receive_text())["type"] == "error"


def test_sessions_routes_use_our_tokens(client):
    assert client.get("/api/sessions").status_code == 401
    assert client.get("/api/sessions", headers=VI).status_code == 200
    r = client.delete("/api/sessions/nope", headers=VI)
    assert r.status_code == 403


def test_sessions_left_open_are_marked_crashed_at_start_up(tmp_path):
    from fastapi.testclient import TestClient
    from sessions.store import SessionStore

    from server.app import create_app

    store = SessionStore.from_url(None, tmp_path)
    sid = store.create_session({"rig": "flexarm-default", "driver": "sim"})
    store.close()
    with TestClient(create_app(make_settings(tmp_path), controllers=controllers(), warm_loop=False)) as c:
        assert c.get(f"/api/sessions/{sid}", headers=VI).json()["end_reason"] == "crashed"


@pytest.fixture(autouse=True)
def _clean(client):
    yield
    stop_all(client)


def test_an_experiment_ending_in_its_first_cycles_is_still_recorded(client, channel):
    r = client.post("/api/experiments", json={"rig": "flexarm-default", "driver": "canopen", "controller": "pd",
                                              "driver_options": {"channel": channel, "emulator": {"silence_after": 2}}},
                    headers=OP)
    assert r.status_code == 201, r.text
    eid = r.json()["id"]
    deadline = time.monotonic() + 20
    while (exp := client.get(f"/api/experiments/{eid}", headers=VI).json())["state"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert exp["end_reason"] == "driver-timeout"
    info = wait_closed(client, exp["session_id"])
    # silent after 2 SYNCs: the run ends when the watchdog (srvhelp.WATCHDOG_CYCLES) runs out, and every cycle
    # until then is in the session
    assert info["end_reason"] == "driver-timeout" and 2 <= info["n_samples"] <= 2 + WATCHDOG_CYCLES + 3
