"""The dashboard's user-effect editor on the REST side (issue 15, spec §3.2): the live check names the
field and token at fault, a user effect saved into a rig version round-trips, and the next analysis of
a session of that rig starts from it (fitted and named like a library effect, ``user:NAME``)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from plant.effects import register_user
from plant.effects.user import load_effects, rig_effects
from plant.rig import load_rig, loads_rig
from plant.simulate import simulate
from srvhelp import OP, VI, controllers, make_settings

RIG = load_rig("flexarm-default")
DRAG = {"name": "drag", "physics": "air drag on the beam", "enters": "hub_torque",
        "expression": "-c*abs(theta_dot)*theta_dot", "params": {"c": 0.001}, "bounds": {"c": [0.0, 0.1]}}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    from fastapi.testclient import TestClient

    from server.app import create_app

    app = create_app(make_settings(tmp_path_factory.mktemp("ue")), controllers=controllers())
    with TestClient(app) as c:
        yield c


def check(c, **changes):
    r = c.post("/api/effects/check", headers=VI, json={"rig": RIG.name, **DRAG, **changes})
    assert r.status_code == 200, r.text
    return r.json()


def test_check_accepts_a_valid_effect_and_gives_its_file(client):
    out = check(client)
    assert out["valid"] is True and out["id"] == "user:drag" and out["symbols"] == ["theta_dot"]
    (ue,) = load_effects(out["toml"])
    assert (ue.name, ue.enters, ue.expression, dict(ue.params), dict(ue.bounds)) == \
        ("drag", "hub_torque", DRAG["expression"], {"c": 0.001}, {"c": (0.0, 0.1)})


@pytest.mark.parametrize("changes, field, token, column", [
    ({"expression": "-c*abs(omega)*theta_dot"}, "expression", "omega", 8),
    ({"expression": "-c*abs(theta_dot)*"}, "expression", None, 19),
    ({"expression": "-c*theta_dot; import os"}, "expression", ";", 13),
    ({"expression": "-c*q9"}, "expression", "q9", None),            # parses; the rig's model has 4 modes
    ({"enters": "elbow_torque"}, "enters", "elbow_torque", None),
    ({"bounds": {"c": [0.1, 0.0]}}, "bounds.c", None, None),
    ({"params": {"c": 0.5}}, "params.c", None, None),                # outside its bounds
    ({"params": {"c": "x"}}, "params.c", None, None),
    ({"bounds": {}}, "bounds.c", None, None),
    ({"params": {"theta": 0.1}, "bounds": {"theta": [0, 1]}}, "params.theta", "theta", None),
    ({"name": "9lives"}, "name", None, None),
])
def test_check_names_the_field_and_token(client, changes, field, token, column):
    out = check(client, **changes)
    assert out["valid"] is False
    (err,) = out["errors"]
    assert err["field"] == field, err
    if token is not None:
        assert err["token"] == token and repr(token) in err["message"], err
    if column is not None:
        assert err["column"] == column, err


def test_check_needs_a_session_or_rig_and_a_token(client):
    body = {k: v for k, v in DRAG.items()}
    assert client.post("/api/effects/check", json=body).status_code == 401
    r = client.post("/api/effects/check", headers=VI, json=body)
    assert r.status_code == 422 and "session or rig" in r.text
    assert client.post("/api/effects/check", headers=VI, json={**body, "session": "nosuch"}).status_code == 404


def _wait(c, job_id, timeout=240.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        j = c.get(f"/api/analysis/{job_id}", headers=VI).json()
        if j["state"] in ("done", "failed"):
            return j
        time.sleep(0.2)
    raise AssertionError(f"analysis job {job_id} did not finish")


def pd(k, t, y):
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))


def test_saved_into_a_rig_version_it_round_trips_and_the_next_analysis_starts_from_it(client):
    text = check(client, params={"c": 0.004})["toml"]
    # only the operator stores
    assert client.post(f"/api/rig-versions/{RIG.name}", headers=VI, json={"effects": text}).status_code == 403
    bad = client.post(f"/api/rig-versions/{RIG.name}", headers=OP,
                      json={"effects": text.replace("theta_dot", "omega", 1)})
    assert bad.status_code == 422 and "'omega'" in bad.text
    r = client.post(f"/api/rig-versions/{RIG.name}", headers=OP, json={"effects": text, "note": "air drag"})
    assert r.status_code == 201, r.text
    meta = r.json()
    stored = client.get(f"/api/rig-versions/{RIG.name}/{meta['digest']}", headers=VI).json()
    back = loads_rig(stored["toml"])
    (ue,) = rig_effects(back)
    (sent,) = load_effects(text)
    assert (ue.id, ue.enters, ue.tree, dict(ue.params), dict(ue.bounds)) == \
        (sent.id, sent.enters, sent.tree, dict(sent.params), dict(sent.bounds))
    assert back == RIG and dict(back.extras) != dict(RIG.extras)   # only the [effect] tables changed
    assert stored["current"] is True and stored["updates"] == {"effect.drag": meta["updates"]["effect.drag"]}

    # a record with that drag (c = 0.006), imported on the plain rig, analysed with no effect file sent
    register_user([sent])
    rec = simulate(RIG, pd, 12.0, ["user:drag:c=0.006"], seed=3)
    r = client.post("/api/sessions/import", headers=OP, data={"rig_name": RIG.name},
                    files={"measurement": ("drag.csv", rec.to_csv_text())})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    job = client.post(f"/api/sessions/{sid}/analysis", headers=OP).json()
    out = _wait(client, job["id"])
    assert out["state"] == "done", out.get("error")
    res = out["result"]
    assert "user:drag" in [c["effect"] for c in res["candidates"]]
    assert res["verdict"] == ["user:drag"] and res["explained"] is True
    c = res["effects"][0]["params"]["c"]
    assert abs(c - 0.006) < 0.1 * 0.006, c
    assert res["user_effects"]["ids"] == ["user:drag"]
    (fitted,) = load_effects(res["user_effects"]["fitted_toml"])
    assert fitted.params["c"] == pytest.approx(c)
    # the switches simulate it with its file, as a page holding a stored result after a restart would
    sim = client.post(f"/api/sessions/{sid}/simulate", headers=VI, json={
        "effects": [{"effect": "user:drag", "params": {"c": c}}], "user_effects": res["user_effects"]["toml"]})
    assert sim.status_code == 200 and sim.json()["fit_percent"] > sim.json()["baseline_fit_percent"]
