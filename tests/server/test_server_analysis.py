"""Analysis through the server (issue 8): jobs on sessions, the switches, the live monitor, guided runs."""

from __future__ import annotations

import time

import pytest

from srvhelp import OP, VI, controllers, make_settings


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    from fastapi.testclient import TestClient

    from server.app import create_app

    app = create_app(make_settings(tmp_path_factory.mktemp("an")), controllers=controllers())
    with TestClient(app) as c:
        yield c


def _run(c, effects, seconds=9.0, seed=3):
    r = c.post("/api/experiments", headers=OP, json={
        "rig": "flexarm-default", "driver": "sim", "controller": "lqr",
        "driver_options": {"effects": effects, "seed": seed}})
    assert r.status_code == 201, r.text
    eid = r.json()["id"]
    t0 = time.monotonic()
    for k, theta in enumerate([0.6, -0.4, 0.8, 0.0, 0.5, -0.6]):
        while time.monotonic() < t0 + 0.5 + 1.4 * k:
            time.sleep(0.02)
        assert c.put(f"/api/experiments/{eid}/setpoint", headers=OP, json={"theta": theta, "duration": 0.8}).status_code == 200
    while time.monotonic() < t0 + seconds:
        time.sleep(0.05)
    mon = c.get(f"/api/experiments/{eid}/monitor", headers=VI).json()
    c.post(f"/api/experiments/{eid}/stop", headers=OP)
    for _ in range(200):
        e = c.get(f"/api/experiments/{eid}", headers=VI).json()
        if e["state"] not in ("starting", "running"):
            break
        time.sleep(0.05)
    return eid, e, mon


def _wait_job(c, job_id, timeout=120.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        j = c.get(f"/api/analysis/{job_id}", headers=VI).json()
        if j["state"] in ("done", "failed"):
            return j
        time.sleep(0.2)
    raise AssertionError(f"analysis job {job_id} did not finish: {j}")


@pytest.fixture(scope="module")
def friction_run(app_client):
    return _run(app_client, ["hub_coulomb_friction:torque=0.08"])


@pytest.fixture(scope="module")
def clean_run(app_client):
    return _run(app_client, [], seed=4)


def test_live_monitor_flags_an_injected_effect(friction_run):
    _, _, mon = friction_run
    assert mon["windows_checked"] >= 8
    assert mon["windows_flagged"] >= 0.5 * mon["windows_checked"]
    assert mon["state"] == "missing-physics" and "missing something" in mon["message"]


def test_live_monitor_stays_quiet_on_a_clean_run(clean_run):
    _, _, mon = clean_run
    assert mon["windows_checked"] >= 8
    assert mon["windows_flagged"] <= 1 and mon["state"] == "watching"


def test_analysis_job_on_a_recorded_session(app_client, friction_run):
    c = app_client
    _, exp, _ = friction_run
    sid = exp["session_id"]
    for _ in range(100):  # the recording closes in its own thread
        if c.get(f"/api/sessions/{sid}", headers=VI).json().get("end_reason"):
            break
        time.sleep(0.05)
    # a viewer's analysis is computed and shown, not stored (server.analysis_jobs); the operator's is stored
    r = c.post(f"/api/sessions/{sid}/analysis", headers=OP)
    assert r.status_code == 202 and r.json()["state"] in ("queued", "running")
    job = _wait_job(c, r.json()["id"])
    assert job["state"] == "done", (job.get("error"), job.get("notes"))
    res = job["result"]
    assert res["verdict"][:1] == ["hub_coulomb_friction"]
    assert res["effects"][0]["params"]["torque"] == pytest.approx(0.08, rel=0.25)
    assert c.get(f"/api/sessions/{sid}", headers=VI).json()["analyses"]  # stored with the session
    series = c.get(f"/api/analysis/{job['id']}/series", headers=VI).json()
    assert set(series) >= {"t", "measured", "baseline", "model", "spectrum", "correlations", "failures", "ladder"}
    assert len(series["t"]) == len(series["measured"]["theta"]) == len(series["model"]["theta"])
    # the switch: the effect on → the fit rises; off → back to the nominal
    on = c.post(f"/api/sessions/{sid}/simulate", headers=VI,
                json={"effects": [{"effect": "hub_coulomb_friction", "params": {"torque": 0.08}}]}).json()
    off = c.post(f"/api/sessions/{sid}/simulate", headers=VI, json={"effects": []}).json()
    assert on["fit_percent"] > off["fit_percent"] and on["cost"] < 0.5 * off["cost"]
    assert off["fit_percent"] == pytest.approx(on["baseline_fit_percent"])
    # the model as the 3D view's ghost while the session is replayed
    ghost_body = {"effects": [{"effect": "hub_coulomb_friction", "params": {"torque": 0.08}}]}
    # the 3D view is one scene for everyone following: a viewer cannot change what the others see
    v = c.post(f"/api/sessions/{sid}/ghost", headers=VI, json=ghost_body)
    assert v.status_code == 403, v.text
    g = c.post(f"/api/sessions/{sid}/ghost", headers=OP, json=ghost_body)
    if g.status_code != 422 or "3D view is not running" not in g.text:
        assert g.status_code == 200, g.text
        assert g.json()["samples"] > 1000 and "hub_coulomb_friction" in g.json()["label"]
    bad = c.post(f"/api/sessions/{sid}/simulate", headers=VI,
                 json={"effects": [{"effect": "hub_coulomb_friction", "params": {"torque": 99}}]})
    assert bad.status_code == 422 and "physical range" in bad.text
    assert c.get("/api/analysis/nope", headers=VI).status_code == 404
    assert c.post(f"/api/sessions/{sid}/analysis").status_code == 401


def test_analysis_of_an_imported_record(app_client, tmp_path):
    from plant.excitation import excitation
    from plant.rig import load_rig
    from plant.simulate import simulate

    c = app_client
    rig = load_rig("flexarm-default")
    rec = simulate(rig, excitation(rig, "pulses", 6.0), 6.0, ["modal_damping:ratio=0.015"], seed=5)
    r = c.post("/api/sessions/import", headers=OP, data={"rig_name": "flexarm-default"},
               files={"measurement": ("damped.csv", rec.to_csv_text(), "text/csv")})
    assert r.status_code in (200, 201), r.text
    sid = r.json()["id"]
    job = _wait_job(c, c.post(f"/api/sessions/{sid}/analysis", headers=VI).json()["id"])
    assert job["state"] == "done" and job["result"]["verdict"] == ["modal_damping"]


def test_guided_programmes(app_client):
    c = app_client
    progs = c.get("/api/guided", params={"rig": "flexarm-default"}, headers=VI).json()
    by_effect = {e: p["id"] for p in progs for e in p["effects"]}
    assert by_effect["hub_coulomb_friction"] == "slow-triangle" and by_effect["sensor_delay"] == "short-pulses"
    assert all(p["why"] and p["steps"] for p in progs)
    assert c.post("/api/programmes", headers=VI, json={"rig": "flexarm-default", "effect": "hub_coulomb_friction"}
                  ).status_code == 403
    bad = c.post("/api/programmes", headers=OP, json={"rig": "flexarm-default", "effect": "payload"})
    assert bad.status_code == 422 and "no guided experiment" in bad.text
    r = c.post("/api/programmes", headers=OP, json={
        "rig": "flexarm-default", "effect": "hub_coulomb_friction", "time_scale": 0.4,
        "driver_options": {"effects": ["hub_coulomb_friction:torque=0.08"], "seed": 9}})
    assert r.status_code == 201, r.text
    eid = r.json()["experiment"]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        run = c.get(f"/api/programmes/{eid}", headers=VI).json()
        if run["state"] in ("done", "failed"):
            break
        time.sleep(0.25)
    assert run["state"] == "done", run
    assert run["steps_sent"] == len(run["programme"]["steps"])
    job = c.get(f"/api/analysis/{run['analysis_job']}", headers=VI).json()
    assert "hub_coulomb_friction" in job["result"]["verdict"]


def test_modeshape_check(app_client):
    rows = app_client.get("/api/modeshapes", params={"table": "B02", "rig": "flexarm-default"}, headers=VI).json()
    r = rows[0]
    assert r["mode"] == 2 and len(r["curve"]["xi"]) == len(r["curve"]["theory"]) == len(r["curve"]["model"])
    assert app_client.get("/api/modeshapes", params={"table": "B99"}, headers=VI).status_code == 422
