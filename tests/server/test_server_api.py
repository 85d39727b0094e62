"""Whole experiments over REST + WebSocket: sim, and canopen ↔ emulator on the virtual bus."""

from __future__ import annotations

import json

import numpy as np
import pytest

from srvhelp import OP, VI, VIEWER, WATCHDOG_CYCLES, start, stop_all, telemetry_until, tweaked_gains, wait_until


@pytest.fixture(autouse=True)
def _clean(client):
    yield
    stop_all(client)


def samples(msgs, name):
    return np.concatenate([m["samples"][name] for m in msgs if m["type"] == "telemetry"] or [[]])


def run_whole_experiment(client, driver, driver_options):
    eid = start(client, driver=driver, driver_options=driver_options)
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["state"] == "running", (exp.get("end_reason"), exp.get("end_detail"), exp.get("error"))
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token={VIEWER}") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["type"] == "hello" and hello["rate_hz"] == 1000.0 and not hello["replay"]
        names = [c["name"] for c in hello["channels"]]
        assert {"t", "theta", "theta_dot", "q1", "q2", "eps1", "torque", "setpoint", "theta_hat"} <= set(names)
        first = telemetry_until(ws, lambda m: m["type"] == "telemetry" and m["first_cycle"] > 300)
        tele = [m for m in first if m["type"] == "telemetry"]
        assert [m["seq"] for m in tele] == list(range(1, len(tele) + 1)), "no frame lost on a fast client"
        cyc = samples(first, "cycle")
        assert np.array_equal(cyc, np.arange(cyc[0], cyc[0] + len(cyc))), "every sample, in order"
        # the hub sends every 20 ms (50 messages/s; bench/loop.py measures the rate and latency); on a
        # shared, loaded VM the event loop can fall behind and batches grow — still far from one a second
        assert sum(m["n"] for m in tele) / len(tele) < 100, "batched, many messages per second"

        r = client.put(f"/api/experiments/{eid}/setpoint", json={"theta": 0.5, "duration": 0.2}, headers=OP)
        sp = r.json()["setpoint"]
        assert r.status_code == 200 and sp["theta"] == 0.5 and sp["duration"] >= 0.2
        gains = client.get(f"/api/experiments/{eid}/gains", headers=VI).json()["gains"]
        new, key = tweaked_gains(gains, 1.1)
        r = client.put(f"/api/experiments/{eid}/gains", json={"gains": new}, headers=OP)
        assert r.status_code == 200, r.text
        # until the loop has told us it applied the gains, and then the arm has had time to move
        applied = []

        def moved(m):
            if m["type"] == "event" and m["kind"] == "gains":
                applied.append(m)
            return bool(applied) and m["type"] == "telemetry" and samples([m], "t")[-1] > 1.6
        msgs = telemetry_until(ws, moved)
        kinds = [m["kind"] for m in msgs if m["type"] == "event"]
        assert kinds[:2] == ["setpoint", "gains"]
        sp = samples(msgs, "setpoint")
        assert sp[-1] == 0.5 and sp[0] < 0.5
        theta = samples(msgs, "theta")
        # the arm leaves 0 and swings about the new setpoint (how well it settles is the controller's business)
        assert abs(theta[:50].mean()) < 0.05 and abs(theta[-500:].mean() - 0.5) < 0.25, "the arm follows the setpoint"
        assert client.get(f"/api/experiments/{eid}/gains", headers=VI).json()["gains"][key] == pytest.approx(new[key])

        # the loop publishes its counters every 50 ms from a side thread, so they may trail the stream by a
        # few cycles (more on a loaded machine): wait until they have caught up with what was streamed
        seen = int(samples(msgs, "cycle")[-1])

        def caught_up():
            status = client.get("/api/status", headers=VI).json()
            loop = next(e for e in status["experiments"] if e["id"] == eid)["loop"]
            return loop if loop["cycles"] >= seen else None
        loop = wait_until(caught_up, what=f"the loop's published cycle count to reach the {seen} streamed")
        # an average over the last seconds. A real-time loop keeps its rate on a loaded machine; one the OS
        # refused real-time scheduling says so, and may be slowed by the load but never stopped by the server
        if loop["realtime"]:
            assert 800 < loop["rate_hz"] < 1200, loop
        else:
            assert 300 < loop["rate_hz"] < 1200 and "not real-time" in loop["warning"], loop
        assert loop["period_error_p99_us"] >= 0 and loop["overruns"] >= 0 and loop["cycles"] >= seen > 0
        assert loop["scheduler"] in ("SCHED_FIFO", "SCHED_OTHER")

        r = client.post(f"/api/experiments/{eid}/stop", headers=OP)
        assert r.status_code == 200 and r.json()["end_reason"] == "stopped"
        tail = telemetry_until(ws, lambda m: m["type"] == "end")
        assert tail[-1]["reason"] == "stopped"
        assert samples(tail, "torque")[-1] == 0.0
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["state"] == "stopped" and exp["end_reason"] == "stopped"
    assert [e["kind"] for e in exp["events"]] == ["setpoint", "gains"]
    return exp


def test_whole_experiment_sim(client):
    run_whole_experiment(client, "sim", {"seed": 1})


def test_whole_experiment_canopen_emulator(client, channel):
    exp = run_whole_experiment(client, "canopen", {"channel": channel, "emulator": {"seed": 1}})
    assert exp["driver"] == "canopen" and exp["driver_options"]["channel"] == channel


def test_emulator_silent_ends_with_driver_timeout(client, channel):
    eid = start(client, driver="canopen", driver_options={"channel": channel, "emulator": {"silence_after": 400}})
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token={VIEWER}") as ws:
        msgs = telemetry_until(ws, lambda m: m["type"] == "end")
    assert msgs[-1]["reason"] == "driver-timeout" and "no fresh data" in msgs[-1]["detail"]
    assert samples(msgs, "torque")[-1] == 0.0
    cycles = samples(msgs, "cycle")
    assert 400 <= cycles[-1] <= 400 + WATCHDOG_CYCLES + 2, "zero torque within the watchdog of the last frame"
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["end_reason"] == "driver-timeout"


def test_estop_latches_until_reset(client):
    eid = start(client)
    r = client.post("/api/estop", headers=OP)
    assert r.status_code == 200 and r.json()["latched"] and eid in r.json()["stopped"]
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["state"] == "stopped" and exp["end_reason"] == "estop"
    r = client.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "pd"},
                    headers=OP)
    assert r.status_code == 409 and "E-stop" in r.json()["detail"]
    assert client.get("/api/status", headers=VI).json()["estop"]["latched"]
    assert client.put(f"/api/experiments/{eid}/setpoint", json={"theta": 0.1}, headers=OP).status_code == 409
    # a finished experiment's stream says hello and ends at once
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token={VIEWER}") as ws:
        msgs = telemetry_until(ws, lambda m: m["type"] == "end", limit=5)
    assert msgs[0]["type"] == "hello" and msgs[-1]["reason"] == "estop"
    assert client.post("/api/estop/reset", headers=OP).json()["latched"] is False
    eid2 = start(client)
    assert client.get(f"/api/experiments/{eid2}", headers=VI).json()["state"] == "running"
    for q, code in ((f"experiment=nope&token={VIEWER}", 4404), (f"experiment={eid}&decimate=0&token={VIEWER}", 4422),
                    (f"experiment={eid}&channels=bogus&token={VIEWER}", 4422)):
        with client.websocket_connect(f"/ws/telemetry?{q}") as ws:
            assert json.loads(ws.receive_text())["type"] == "error"
            with pytest.raises(Exception) as exc:
                ws.receive_text()
            assert getattr(exc.value, "code", None) == code


def test_two_rigs_scara_cartesian_setpoint_and_decimation(client):
    """Both rigs at once (one experiment per rig); a SCARA Cartesian target; a decimated stream."""
    arm = start(client)
    r = client.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "pd"},
                    headers=OP)
    assert r.status_code == 409 and "already running" in r.json()["detail"]
    eid = start(client, rig="chula2-default")
    running = {e["id"] for e in client.get("/api/status", headers=VI).json()["experiments"]}
    assert {arm, eid} <= running
    # from the stretched arm (θ₂ = 0, singular) no straight line leads anywhere: the planner says so
    r = client.put(f"/api/experiments/{eid}/setpoint", json={"x": 0.8, "y": 0.5, "z": 0.3}, headers=OP)
    assert r.status_code == 422 and "singular" in r.json()["detail"][0]["msg"]
    r = client.put(f"/api/experiments/{eid}/setpoint", json={"theta1": 0.3, "theta2": 0.8, "d3": 0.25,
                                                             "duration": 0}, headers=OP)
    assert r.status_code == 200, r.text
    r = client.put(f"/api/experiments/{eid}/setpoint", json={"x": 0.8, "y": 0.5, "z": 0.3}, headers=OP)
    assert r.status_code == 200, r.text
    sp = r.json()["setpoint"]
    from plant.rig import load_rig
    from plant.scara.kinematics import forward

    assert np.allclose(forward(load_rig("chula2-default"), [sp["theta1"], sp["theta2"], sp["d3"]]),
                       [0.8, 0.5, 0.3])
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&decimate=10&channels=theta1,x&token={VIEWER}") \
            as ws:
        hello = json.loads(ws.receive_text())
        assert [c["name"] for c in hello["channels"]] == ["t", "cycle", "theta1", "x"]
        msgs = telemetry_until(ws, lambda m: m["type"] == "telemetry" and m["samples"]["t"][-1] > 0.5)
    tele = [m for m in msgs if m["type"] == "telemetry"]
    cyc = samples(tele, "cycle")
    assert (cyc % 10 == 0).all() and (np.diff(cyc) == 10).all()
    assert set(tele[-1]["samples"]) == {"t", "cycle", "theta1", "x"}


def test_a_failing_tick_consumer_is_reported_not_fatal(client):
    import fastapi

    app = client.app
    while not isinstance(app, fastapi.FastAPI):   # the test client may wrap the app
        app = app.app
    manager = app.state.manager

    def broken(exp):
        raise RuntimeError("store unreachable")

    manager.consumer_factories.append(broken)
    try:
        eid = start(client)
        status = client.get("/api/status", headers=VI).json()
        assert any(eid in w and "store unreachable" in w for w in status["warnings"])
        assert client.get(f"/api/experiments/{eid}", headers=VI).json()["state"] == "running"
    finally:
        manager.consumer_factories.remove(broken)
