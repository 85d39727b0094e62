"""Drive faults served: an EMCY ends the experiment and reaches the stream and the experiment's
events; a start on a faulted drive says what the fault is; the operator's fault reset clears it."""

from __future__ import annotations

import time

import pytest

from srvhelp import OP, VI, VIEWER, start, stop_all, telemetry_until

RESET = "/api/drivers/canopen/fault-reset"


@pytest.fixture(autouse=True)
def _clean(client):
    yield
    stop_all(client)


def test_fault_emcy_ends_the_experiment_and_is_kept_as_an_event(client, channel):
    eid = start(client, driver="canopen",
                driver_options={"channel": channel, "emulator": {"seed": 1, "fault_after": 1500,
                                                                  "fault_code": 0x4310}})
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token={VIEWER}") as ws:
        msgs = telemetry_until(ws, lambda m: m["type"] == "end", limit=5000)
    emcy = [m for m in msgs if m["type"] == "event" and m["kind"] == "emcy"]
    assert len(emcy) == 1 and emcy[0]["payload"]["code"] == 0x4310
    assert emcy[0]["payload"]["words"] == "drive temperature too high" and emcy[0]["payload"]["node"] == "amplifier"
    end = msgs[-1]
    assert end["reason"] == "error"
    for part in ("'amplifier'", "0x4310", "drive temperature too high", "0x603F = 0x4310"):
        assert part in end["detail"]
    torque = [v for m in msgs if m["type"] == "telemetry" for v in m["samples"]["torque"]]
    assert torque[-1] == 0.0
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["end_reason"] == "error" and "0x603F = 0x4310" in exp["end_detail"]
    kinds = [e["kind"] for e in exp["events"]]
    assert "emcy" in kinds and "fault" in kinds
    # and the session keeps them, in order, before the stop
    deadline = time.monotonic() + 20
    while (info := client.get(f"/api/sessions/{exp['session_id']}", headers=VI).json())["end_reason"] is None:
        assert time.monotonic() < deadline, "the session was not closed"
        time.sleep(0.05)
    stored = [(e["kind"], (e["payload"] or {}).get("code")) for e in info["events"]]
    assert stored[:2] == [("emcy", 0x4310), ("fault", 0x4310)] and stored[-1][0] == "stopped", stored


def test_fault_reset_needs_the_operator(client):
    body = {"rig": "flexarm-default", "driver_options": {"emulator": {}}}
    r = client.post(RESET, json=body)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert client.post("/api/drivers/nope/fault-reset", json=body).status_code == 401   # before any lookup
    r = client.post(RESET, json=body, headers=VI)
    assert r.status_code == 403 and "operator" in r.json()["detail"]


def test_fault_reset_refuses_bad_requests(client):
    r = client.post("/api/drivers/nope/fault-reset", json={"rig": "flexarm-default"}, headers=OP)
    assert r.status_code == 404 and "canopen" in r.json()["detail"]
    r = client.post("/api/drivers/sim/fault-reset", json={"rig": "flexarm-default"}, headers=OP)
    assert r.status_code == 409 and "no fault reset" in r.json()["detail"]
    r = client.post(RESET, json={"rig": "flexarm-default", "driver_options": {"bitrate": -1}}, headers=OP)
    assert r.status_code == 422 and "bitrate" in r.text
    r = client.post(RESET, json={"rig": "flexarm-default", "node": "daq", "driver_options": {"emulator": {}}},
                    headers=OP)
    assert r.status_code == 422 and "not an amplifier" in r.text
    eid = start(client)   # something runs on the rig: the reset would open its drives beside the loop
    r = client.post(RESET, json={"rig": "flexarm-default", "driver_options": {"emulator": {}}}, headers=OP)
    assert r.status_code == 409 and eid in r.json()["detail"] and "stop it" in r.json()["detail"]


def test_start_on_a_faulted_drive_names_the_fault_and_the_reset_clears_it(client):
    opts = {"emulator": {"fault_after": 0, "fault_code": 0x3210}}   # the amplifier boots in fault
    r = client.post("/api/experiments", json={"rig": "flexarm-default", "driver": "canopen", "controller": "pd",
                                              "driver_options": opts}, headers=OP)
    assert r.status_code == 503
    detail = r.json()["detail"]
    for part in ("'amplifier'", "fault state", "0x603F = 0x3210", "DC-link over-voltage", "fault-reset"):
        assert part in detail, detail
    r = client.post(RESET, json={"rig": "flexarm-default", "driver_options": opts}, headers=OP)
    assert r.status_code == 200, r.text
    out = r.json()
    amp = out["amplifiers"][0]
    assert (amp["node"], amp["was"], amp["fault_hex"], amp["fault"], amp["now"], amp["cleared"]) == \
        ("amplifier", "fault", "0x3210", "DC-link over-voltage", "switch on disabled", True)
    # the EMCYs heard meanwhile end with the error reset (the emulator's boot-time fault EMCY may come first)
    assert amp["emcy"][-1]["reset"] and all(e["code"] == 0x3210 for e in amp["emcy"][:-1])
    assert out["faults_cleared"] == ["amplifier"]
