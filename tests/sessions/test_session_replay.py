"""Replay: pacing by a fake clock, pause, seek, speed, decimation, events, and the live message format."""

from __future__ import annotations

import asyncio
import json
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi import FastAPI, WebSocket
from fastapi.testclient import TestClient

from drivers import telemetry
from sessions.replay import ReplayControl, replay_messages, serve_replay
from sessiondata import ticks, write_session

NAMES = telemetry.names("flexible_arm")
C = telemetry.index("flexible_arm")


class FakeClock:
    """Wall clock for the replay: only ``sleep`` moves it."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    async def sleep(self, dt: float) -> None:
        self.t += dt


def run(store, sid, script=None, **kw):
    """All messages of a replay; ``script(i, msg, control)`` may steer it after each message."""
    clock = FakeClock()
    control = ReplayControl(kw.pop("speed", 1.0))

    async def go():
        out = []
        async for m in replay_messages(store, sid, control=control, clock=clock, sleep=clock.sleep, **kw):
            out.append(m)
            if script:
                script(len(out) - 1, m, control, clock)
        return out

    return asyncio.run(go()), clock


def rows_of(msgs, name="t"):
    return [v for m in msgs if m["type"] == "telemetry" for v in m["samples"][name]]


@pytest.fixture
def session(store):
    X = ticks("flexible_arm", 2.0)
    sid = write_session(store, X)
    store.add_event(sid, X[500, 0], "setpoint", {"theta": 0.3})
    store.add_event(sid, X[1500, 0], "gains", {"K": [1, 2]})
    return sid, X


def test_real_time_replay_sends_every_sample_once_in_order(store, session):
    sid, X = session
    msgs, clock = run(store, sid)
    assert msgs[0]["type"] == "hello" and msgs[0]["replay"] is True and msgs[0]["rate_hz"] == 1000.0
    assert [c["name"] for c in msgs[0]["channels"]] == NAMES and msgs[0]["channels"][C["theta"]] == {"name": "theta",
                                                                                            "unit": "rad"}
    assert msgs[-1] == {"type": "end", "experiment": None, "session": sid, "replay": True,
                        "reason": "replay-finished", "detail": ""}
    assert rows_of(msgs) == X[:, 0].tolist()
    assert rows_of(msgs, "theta") == X[:, C["theta"]].tolist()
    tele = [m for m in msgs if m["type"] == "telemetry"]
    assert [m["seq"] for m in tele] == list(range(1, len(tele) + 1))
    assert all(m["replay"] and m["dropped_samples"] == 0 and m["n"] == len(m["samples"]["t"]) for m in tele)
    assert np.median([m["n"] for m in tele]) == 20              # 20 ms of wall clock = 20 samples at 1x
    assert clock.t - 100.0 == pytest.approx(X[-1, 0] - X[0, 0], abs=0.03)
    assert all(v is None for v in tele[0]["samples"]["q1_hat"])  # NaN (no estimator) is null, as live


def test_events_arrive_where_they_happened(store, session):
    sid, X = session
    msgs, _ = run(store, sid)
    kinds = [(m["type"], m.get("kind")) for m in msgs if m["type"] == "event"]
    assert kinds == [("event", "setpoint"), ("event", "gains")]
    i = next(k for k, m in enumerate(msgs) if m["type"] == "event")
    assert rows_of(msgs[:i])[-1] < X[500, 0] <= rows_of(msgs[:i + 2])[-1]


@pytest.mark.parametrize("speed", [0.25, 2.0, 8.0])
def test_speed_scales_session_time_per_wall_time(store, session, speed):
    sid, X = session
    msgs, clock = run(store, sid, speed=speed)
    assert rows_of(msgs) == X[:, 0].tolist()
    assert (X[-1, 0] - X[0, 0]) / (clock.t - 100.0) == pytest.approx(speed, rel=0.05)


def test_pause_holds_the_position_and_resumes_without_a_hole(store, session):
    sid, X = session
    state = {}

    def script(i, m, control, clock):
        if m["type"] == "telemetry" and m["seq"] == 10 and "paused_at" not in state:
            control.pause()
            state["paused_at"], state["wall"] = m["position"], clock.t
        elif "paused_at" in state and "resumed" not in state and clock.t - state["wall"] > 1.0:
            control.pause(False)
            state["resumed"] = True

    msgs, _ = run(store, sid, script=script)
    assert rows_of(msgs) == X[:, 0].tolist()                  # nothing skipped, nothing twice
    paused = [m for m in msgs if m["type"] == "replay" and m["paused"]]
    assert len(paused) >= 4 and all(m["position"] == pytest.approx(state["paused_at"]) for m in paused)
    k = msgs.index(paused[0])
    later = next(m for m in msgs[k:] if m["type"] == "telemetry")
    assert later["samples"]["t"][0] >= state["paused_at"] and not later["paused"]


def test_seek_jumps_and_says_so(store, session):
    sid, X = session

    def script(i, m, control, clock):
        if m["type"] == "telemetry" and m["seq"] == 5:
            control.seek(1.5)

    msgs, _ = run(store, sid, script=script)
    k = next(i for i, m in enumerate(msgs) if m["type"] == "replay" and m["seek"])
    assert msgs[k]["position"] == 1.5
    after = rows_of(msgs[k:])
    assert after[0] >= 1.5 and after == X[X[:, 0] >= after[0], 0].tolist()
    assert ("event", "setpoint") not in [(m["type"], m.get("kind")) for m in msgs[k:]]


def test_decimation_and_channel_subset_as_the_live_stream(store, session):
    sid, X = session
    msgs, _ = run(store, sid, decimate=10, channels=["t", "cycle", "theta"])
    tele = [m for m in msgs if m["type"] == "telemetry"]
    assert all(list(m["samples"]) == ["t", "cycle", "theta"] and m["decimate"] == 10 for m in tele)
    assert rows_of(msgs, "cycle") == list(range(0, 2000, 10))
    assert tele[0]["first_cycle"] == 0


def test_bad_requests_are_refused(store, session):
    sid, _ = session
    for kw in ({"speed": 16.0}, {"speed": 0.1}, {"decimate": 0}, {"channels": ["nope"]}):
        with pytest.raises(ValueError):
            run(store, sid, **kw)
    c = ReplayControl()
    for bad in ({"speed": "fast"}, {"speed": True}, {"pause": "yes"}, {"seek": float("nan")}, {"seek": "1"},
                {"rewind": 1}, [1]):
        with pytest.raises(ValueError):
            c.apply(bad)
    assert (c.speed, c.paused) == (1.0, False)
    c.apply({"speed": 4, "pause": True})
    assert (c.speed, c.paused) == (4.0, True)


def test_message_keys_mirror_the_live_stream(store, session):
    stream = pytest.importorskip("server.stream", reason="server/stream.py (issue 5) not present")
    sid, X = session
    exp = SimpleNamespace(id="e1", kind="flexible_arm", rig_name="flexarm-default", rate_hz=1000.0, ring=None)
    hub = stream.TelemetryHub(exp)
    live_hello = json.loads(hub.hello(1, tuple(NAMES)))
    client = hub.subscribe(1, tuple(NAMES))
    hub.on_rows(X[:20], 0, 0)
    live = json.loads(client.queue.get_nowait())
    msgs, _ = run(store, sid)
    replay_hello = msgs[0]
    replay = next(m for m in msgs if m["type"] == "telemetry")
    assert set(live_hello) <= set(replay_hello) and replay_hello["replay"] is True and live_hello["replay"] is False
    assert set(live) <= set(replay) and set(live["samples"]) == set(replay["samples"])
    assert replay["samples"]["theta"][:20] == live["samples"]["theta"]


def test_serve_replay_over_a_websocket(store, session):
    sid, X = session
    app = FastAPI()

    @app.websocket("/ws/replay")
    async def ws_replay(ws: WebSocket):
        await ws.accept()
        await serve_replay(ws, store, sid, speed=8.0)

    with TestClient(app) as c, c.websocket_connect("/ws/replay") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        ws.send_text(json.dumps({"speed": 99}))
        seen, errors = [], []
        while True:
            m = json.loads(ws.receive_text())
            if m["type"] == "error":
                errors.append(m)
            elif m["type"] == "telemetry":
                seen += m["samples"]["t"]
            elif m["type"] == "end":
                break
    assert seen == X[:, 0].tolist()
    assert len(errors) == 1 and "speed" in errors[0]["msg"]
