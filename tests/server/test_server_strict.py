"""Issue 13: strict input, auth before existence, tokens out of URLs and logs, bounded queues and uploads.

Every check goes through the real app (TestClient with its lifespan), the real
session store (SQLite in a temporary folder) and the real logging machinery.
"""

from __future__ import annotations

import io
import logging
import threading

import pytest

from srvhelp import OP, OPERATOR, VI, VIEWER, start, stop_all

CSV = "t,torque,theta,theta_dot,eps1,eps2,eps3\n" + "".join(f"{i / 1000},0,0,0,0,0,0\n" for i in range(200))


def imported(client) -> str:
    r = client.post("/api/sessions/import", files={"measurement": ("m.csv", CSV)},
                    data={"rig_name": "flexarm-default"}, headers=OP)
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.fixture(scope="module")
def sid(client):
    return imported(client)


@pytest.fixture(scope="module")
def eid(client):
    e = start(client)
    yield e
    stop_all(client)


def first(r, status=422):
    assert r.status_code == status, r.text
    return r.json()["detail"][0]


# ---------------------------------------------------------------- non-finite and strict numbers
@pytest.mark.parametrize("field", ["t0", "t1"])
@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "Infinity", "1e308", "-1e308", "1e400"])
def test_samples_refuse_non_finite_and_absurd_times_naming_the_field(client, sid, field, value):
    d = first(client.get(f"/api/sessions/{sid}/samples", params={field: value}, headers=VI))
    assert d["loc"] == ["query", field] and d["input"] == value


def test_samples_still_answer_finite_windows(client, sid):
    r = client.get(f"/api/sessions/{sid}/samples", params={"t0": 0.05, "t1": 0.1}, headers=VI)
    assert r.status_code == 200 and r.json()["n"] == 51
    r = client.get(f"/api/sessions/{sid}/samples", params={"t0": 5e8}, headers=VI)   # after the end: empty
    assert r.status_code == 200 and r.json()["n"] == 0


@pytest.mark.parametrize("body,field", [
    ({"theta": True}, "theta"), ({"theta": False}, "theta"), ({"theta": "0.3"}, "theta"),
    ({"theta": 0.3, "duration": True}, "duration"), ({"theta": 0.3, "duration": "1"}, "duration"),
    ({"theta": [0.3]}, "theta"),
])
def test_setpoint_booleans_and_strings_are_not_numbers(client, eid, body, field):
    before = client.get(f"/api/experiments/{eid}", headers=VI).json()["setpoint"]
    d = first(client.put(f"/api/experiments/{eid}/setpoint", json=body, headers=OP))
    assert d["loc"][-1] == field and d["input"] == body[field]
    assert client.get(f"/api/experiments/{eid}", headers=VI).json()["setpoint"] == before   # nothing moved


def test_an_integer_setpoint_is_a_number(client, eid):
    r = client.put(f"/api/experiments/{eid}/setpoint", json={"theta": 0, "duration": 0}, headers=OP)
    assert r.status_code == 200, r.text


def test_gains_force_must_be_a_boolean(client, eid):
    d = first(client.put(f"/api/experiments/{eid}/gains", json={"gains": {}, "force": "yes"}, headers=OP))
    assert d["loc"][-1] == "force"


@pytest.mark.parametrize("updates,key", [
    ({"sampling.rate": 1e12}, "sampling.rate"), ({"sampling.rate": 0.5}, "sampling.rate"),
    ({"arm.length": 1e3}, "arm.length"), ({"motor.peak_torque": 1e9}, "motor.peak_torque"),
])
def test_rig_versions_out_of_range_are_refused_with_unit_and_range(client, updates, key):
    d = first(client.post("/api/rig-versions/flexarm-default", json={"updates": updates}, headers=OP))
    assert key in d["loc"] and "must be between" in d["msg"] and d["input"] == updates[key]


@pytest.mark.parametrize("value", [True, "0.13", None])
def test_rig_versions_values_are_strict(client, value):
    r = client.post("/api/rig-versions/flexarm-default", json={"updates": {"tip.mass": value}}, headers=OP)
    if value == "0.13":   # a string is a string (for a key like motor.model); the rig refuses it as a number
        assert r.status_code == 422 and "tip.mass" in r.text
    else:
        d = first(r)
        assert d["loc"][:3] == ["body", "updates", "tip.mass"]


def test_view3d_follow_and_options_are_strict():
    from pydantic import ValidationError

    from server.routes.viser import FollowIn, OptionsIn

    for bad in ({"exaggeration": True}, {"exaggeration": "10"}, {"exaggeration": float("nan")}):
        with pytest.raises(ValidationError):
            OptionsIn.model_validate(bad)
    for bad in ({"session": "s", "position": True}, {"session": "s", "position": float("inf")},
                {"session": "s", "position": 0, "paused": "no"}):
        with pytest.raises(ValidationError):
            FollowIn.model_validate(bad)
    assert OptionsIn.model_validate({"exaggeration": 10}).exaggeration == 10.0


# ---------------------------------------------------------------- 401 before 404, 403 before 404
def _templated_operations(client):
    spec = client.get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        if "{" not in path:
            continue
        for method, op in ops.items():
            yield method.upper(), path, op


def test_every_route_with_an_id_asks_for_the_token_first(client):
    seen = 0
    for method, path, _op in _templated_operations(client):
        url = path
        for name in ("experiment_id", "session_id", "job_id", "name", "digest"):
            url = url.replace("{" + name + "}", "no-such-thing-13")
        assert "{" not in url, path
        r = client.request(method, url)
        assert r.status_code == 401, f"{method} {path} without a token: {r.status_code} {r.text[:200]}"
        seen += 1
    assert seen >= 15


def test_operator_routes_refuse_a_viewer_before_looking_up_the_id(client, eid):
    for url in ("/api/experiments/no-such-thing/stop", f"/api/experiments/{eid}/stop"):
        assert client.post(url, headers=VI).status_code == 403
    for url in ("/api/experiments/no-such-thing/setpoint", f"/api/experiments/{eid}/setpoint"):
        assert client.put(url, json={"theta": 0.1}, headers=VI).status_code == 403
    assert client.post("/api/experiments/unknown/stop").status_code == 401
    assert client.post("/api/experiments/unknown/stop", headers=OP).status_code == 404


# ---------------------------------------------------------------- WebSockets without a token in the URL
def test_websocket_authenticates_with_the_header_or_the_same_site_cookie(client, eid):
    from starlette.websockets import WebSocketDisconnect

    with client.websocket_connect(f"/ws/telemetry?experiment={eid}", headers=OP) as ws:
        assert ws.receive_json()["type"] == "hello"
    client.cookies.set("armlab_token", VIEWER)
    try:
        with client.websocket_connect(f"/ws/telemetry?experiment={eid}") as ws:
            assert ws.receive_json()["type"] == "hello"
        with pytest.raises(WebSocketDisconnect) as e:   # the cookie from another site's page: refused
            with client.websocket_connect(f"/ws/telemetry?experiment={eid}",
                                          headers={"origin": "http://evil.example"}) as ws:
                ws.receive_json()
        assert e.value.code == 1008
    finally:
        client.cookies.clear()
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect(f"/ws/telemetry?experiment={eid}", headers={"Authorization": "Bearer nope"}):
            pass


def test_the_dashboard_builds_no_url_with_a_token():
    """Every WebSocket of the dashboard is opened through Api.socketUrl, which adds no token."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "frontend"
    for js in [p for p in root.rglob("*.js") if "vendor" not in p.parts]:
        text = js.read_text()
        assert not re.search(r"[?&]token=\$\{|token: *this\.token|\btoken=['\"`]? *\+", text), js
        for m in re.finditer(r"new WebSocket\(([^)]*)\)", text):
            assert "socketUrl" in m.group(1) or m.group(1).strip() == "url", f"{js}: {m.group(0)}"
    api = (root / "api.js").read_text()
    assert "stream(params, handlers)" in api and "this.socketUrl('/ws/telemetry'" in api


# ---------------------------------------------------------------- the access log
def test_uvicorn_access_and_websocket_lines_are_redacted():
    from uvicorn.logging import AccessFormatter

    from server.auth import install_redaction

    install_redaction()
    install_redaction()   # idempotent
    out = io.StringIO()
    handler, ws_handler = logging.StreamHandler(out), logging.StreamHandler(out)
    handler.setFormatter(AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False))
    ws_handler.setFormatter(logging.Formatter("%(message)s"))
    access, error = logging.getLogger("uvicorn.access"), logging.getLogger("uvicorn.error")
    access.addHandler(handler)
    error.addHandler(ws_handler)
    old = access.level, error.level
    access.setLevel(logging.INFO)
    error.setLevel(logging.INFO)
    try:
        # uvicorn's own calls (h11_impl and websockets_sansio_impl), with their arguments
        access.info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5", "GET", f"/?token={OPERATOR}", "1.1", 200)
        error.info('%s - "WebSocket %s" [accepted]', "127.0.0.1:5", f"/ws/telemetry?experiment=x&token={VIEWER}")
    finally:
        access.removeHandler(handler)
        error.removeHandler(ws_handler)
        access.setLevel(old[0])
        error.setLevel(old[1])
    text = out.getvalue()
    assert OPERATOR not in text and VIEWER not in text, text
    assert "token=***" in text and "experiment=x" in text and "200" in text


# ---------------------------------------------------------------- bounded uploads
def test_an_upload_over_the_limit_is_refused_before_it_is_parsed(tmp_path):
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from sessions.api import make_router
    from sessions.store import SessionStore

    store = SessionStore.from_url(None, tmp_path)
    app = FastAPI()
    app.include_router(make_router(store, lambda: "operator", lambda: "operator", max_upload_bytes=100_000))
    try:
        with TestClient(app) as c:
            big = "t,torque,theta,theta_dot,eps1,eps2,eps3\n" + "0,0,0,0,0,0,0\n" * 20_000   # 300 kB
            r = c.post("/api/sessions/import", files={"measurement": ("m.csv", big)}, data={"rig_name": "flexarm-default"})
            assert r.status_code == 413 and "MiB" in r.json()["detail"]

            def chunks():   # no Content-Length: counted as it arrives
                yield b"--b\r\nContent-Disposition: form-data; name=\"measurement\"; filename=\"m.csv\"\r\n\r\n"
                for _ in range(100):
                    yield b"0" * 4096
            r = c.post("/api/sessions/import", content=chunks(),
                       headers={"content-type": "multipart/form-data; boundary=b"})
            assert r.status_code == 413, r.text
            r = c.post("/api/sessions/import", files={"measurement": ("m.csv", CSV)}, data={"rig_name": "flexarm-default"})
            assert r.status_code == 201, r.text
            assert store.list_sessions()[1] == 1   # only the small one was stored
    finally:
        store.close()


def test_read_bounded_stops_an_unbounded_file():
    from plant.errors import MeasurementError, RigError
    from sessions.importer import read_bounded

    with pytest.raises(MeasurementError, match="larger than the import limit of 1 MiB"):
        read_bounded("/dev/zero", "measurement", limit=2**20)
    with pytest.raises(RigError, match="larger than the import limit"):
        read_bounded("/dev/zero", "rig", limit=2**20)


# ---------------------------------------------------------------- the analysis queue
def test_the_job_queue_is_bounded_and_a_viewer_stores_nothing(tmp_path):
    from sessions.importer import import_measurement
    from sessions.store import SessionStore
    from server.analysis_jobs import AnalysisJobs, QueueFull
    from plant.rig import builtin_rig_path

    store = SessionStore.from_url(None, tmp_path)
    rig = builtin_rig_path("flexarm-default").read_bytes()
    ids = [import_measurement(store, rig, CSV) for _ in range(4)]
    jobs = AnalysisJobs(lambda: store, max_pending=2)
    gate = threading.Event()
    jobs._pool.submit(gate.wait)          # hold the one worker, so queued jobs stay queued
    try:
        a = jobs.start(ids[0], keep=False)
        assert jobs.start(ids[0], keep=False) is a          # the same request twice: the same job
        jobs.start(ids[1], keep=True)
        with pytest.raises(QueueFull, match="at most 2"):
            jobs.start(ids[2], keep=False)
    finally:
        gate.set()
    jobs._pool.submit(lambda: None).result(timeout=600)   # one worker, FIFO: every job before it has ended
    assert all(j.state in ("done", "failed") for j in jobs._jobs.values())
    assert a.view()["stored"] is False and a.analysis_id is None
    assert store.get_session(ids[0])["analyses"] == []       # the viewer's result was not written
    jobs.start(ids[2], keep=False)                           # room again
    jobs.close()
    store.close()


def test_a_full_queue_answers_429(client, sid, monkeypatch):
    monkeypatch.setattr(client.app.state.analysis_jobs, "max_pending", 0)   # the real queue, with no room
    r = client.post(f"/api/sessions/{sid}/analysis", headers=VI)
    assert r.status_code == 429 and r.headers["retry-after"] and "at most 0" in r.json()["detail"]
