"""Access: every command route refuses a missing and a viewer token; reads need a token."""

from __future__ import annotations

import json

import pytest

from srvhelp import OP, OPERATOR, VI, VIEWER, start, stop_all


@pytest.fixture(scope="module")
def eid(client):
    e = start(client)
    yield e
    stop_all(client)


def commands(eid):
    """Every route that moves a rig or changes gains (method, path, body)."""
    return [("POST", "/api/experiments", {"rig": "chula2-default", "driver": "sim", "controller": "pid"}),
            ("POST", f"/api/experiments/{eid}/stop", None),
            ("PUT", f"/api/experiments/{eid}/setpoint", {"theta": 0.1}),
            ("PUT", f"/api/experiments/{eid}/gains", {"gains": {}}),
            ("POST", "/api/estop", None),
            ("POST", "/api/estop/reset", None),
            ("POST", "/api/programmes", {"rig": "flexarm-default", "effect": "hub_coulomb_friction"}),
            ("POST", "/api/drivers/canopen/fault-reset", {"rig": "chula2-default", "driver_options": {"emulator": {}}})]


# Mutating routes that command no rig (they compute, or change what new runs will use), and the
# token they need. Every other mutating route must be in commands() above.
NOT_COMMANDS = {
    ("POST", "/api/identify/sessions/{session_id}"): "viewer",   # identification of a stored session
    ("POST", "/api/rig-versions/{name}"): "operator",            # a corrected rig file for new runs
    ("POST", "/api/effects/check"): "viewer",                    # the user-effect editor's check: computes only
    ("PUT", "/api/view3d/options"): "viewer",                    # how the 3D view draws
    ("PUT", "/api/view3d/follow"): "viewer",
    ("DELETE", "/api/view3d/follow"): "viewer",
}


def test_the_command_list_covers_every_mutating_route(client, eid):
    paths = client.get("/openapi.json").json()["paths"]
    routes = {(m.upper(), p) for p, ops in paths.items() for m in ops if m in ("post", "put", "delete", "patch")}
    listed = {(m, p.replace(eid, "{experiment_id}").replace("/drivers/canopen/", "/drivers/{name}/"))
              for m, p, _ in commands(eid)}
    mine = {x for x in routes if not x[1].startswith("/api/sessions")}
    assert listed <= mine
    assert mine - listed <= set(NOT_COMMANDS), f"mutating routes neither commands nor listed: {mine - listed - set(NOT_COMMANDS)}"


def test_rig_version_acceptance_needs_the_operator(client):
    r = client.post("/api/rig-versions/flexarm-default", json={"updates": {"tip.mass": 0.12}}, headers=VI)
    assert r.status_code == 403


@pytest.mark.parametrize("i", range(8))
def test_command_refuses_missing_and_viewer_token(client, eid, i):
    method, path, body = commands(eid)[i]
    r = client.request(method, path, json=body)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    r = client.request(method, path, json=body, headers={"Authorization": "Bearer not-a-token"})
    assert r.status_code == 401
    r = client.request(method, path, json=body, headers=VI)
    assert r.status_code == 403 and "operator" in r.json()["detail"]
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["state"] == "running" and exp["events"] == [], "refused requests never reach the loop"
    assert not client.get("/api/status", headers=VI).json()["estop"]["latched"]


@pytest.mark.parametrize("path", ["/api/status", "/api/rigs", "/api/drivers", "/api/experiments"])
def test_reads_need_any_token(client, path):
    assert client.get(path).status_code == 401
    assert client.get(path, headers=VI).status_code == 200
    assert client.get(path, headers=OP).status_code == 200


def test_experiment_reads(client, eid):
    for path in (f"/api/experiments/{eid}", f"/api/experiments/{eid}/gains"):
        assert client.get(path).status_code == 401
        assert client.get(path, headers=VI).status_code == 200


def test_health_is_open(client):
    assert client.get("/api/health").json()["status"] == "ok"


def test_websocket_token_query_or_cookie(client, eid):
    from starlette.websockets import WebSocketDisconnect

    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect(f"/ws/telemetry?experiment={eid}"):
            pass
    assert exc.value.code == 1008
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token=wrong"):
            pass
    with client.websocket_connect(f"/ws/telemetry?experiment={eid}&token={VIEWER}") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
    client.cookies.set("armlab_token", OPERATOR)
    try:
        with client.websocket_connect(f"/ws/telemetry?experiment={eid}") as ws:
            assert json.loads(ws.receive_text())["type"] == "hello"
        with pytest.raises(WebSocketDisconnect):   # the cookie does not ride along from another site
            with client.websocket_connect(f"/ws/telemetry?experiment={eid}", headers={"origin": "http://evil.example"}):
                pass
    finally:
        client.cookies.clear()


def test_tokens_are_generated_when_not_set(tmp_path):
    from server.settings import Settings, with_tokens

    s, generated = with_tokens(Settings(data_dir=tmp_path))
    assert generated and len(s.operator_token) >= 24 and s.operator_token != s.viewer_token
    s2, again = with_tokens(s)
    assert not again and s2 is s


def test_defaults_bind_loopback(monkeypatch):
    from server.settings import Settings

    for k in ("ARMLAB_HOST", "ARMLAB_PORT"):
        monkeypatch.delenv(k, raising=False)
    s = Settings()
    assert (s.host, s.port) == ("127.0.0.1", 8000)
    monkeypatch.setenv("ARMLAB_PORT", "8123")
    monkeypatch.setenv("ARMLAB_LOOP__PRIORITY", "70")
    monkeypatch.setenv("ARMLAB_VISER_PORT", "9001")
    s = Settings()
    assert s.port == 8123 and s.loop.priority == 70 and s.viser_port == 9001
