"""REST: identify a recorded session, accept its correction into a new rig version; the session keeps its own.

The routes run on a small app with the server's own auth dependencies and
the sessions router, so the test does not depend on how ``create_app``
mounts them (the mount in ``server/app.py`` is still to be made).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

import pytest
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.testclient import TestClient

from analysis.identify.versions import RigVersions
from idhelp import RIG, doublet
from plant.errors import InputError
from plant.rig import loads_rig, rig_digest, with_values
from plant.simulate import simulate

OP, VI = "operator-token-identify", "viewer-token-identify"
AS_OP, AS_VI = {"Authorization": f"Bearer {OP}"}, {"Authorization": f"Bearer {VI}"}


@pytest.fixture(scope="module")
def tip_csv() -> bytes:
    rec = simulate(with_values(RIG, {"tip.mass": 0.13}), doublet(), 20.0, ["modal_damping:ratio=0.01"], seed=11)
    return rec.to_csv_text().encode()


@pytest.fixture
def client(tmp_path):
    from server.auth import Tokens, require_operator, require_viewer
    from server.routes import identify as routes
    from sessions.api import make_router
    from sessions.store import SessionStore

    app = FastAPI()
    app.state.tokens = Tokens(OP, VI)
    app.state.settings = SimpleNamespace(data_dir=tmp_path)
    app.state.store = SessionStore.from_url(None, tmp_path)
    app.state.manager = SimpleNamespace(rigs={RIG.name: (RIG, "built-in")})

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError) -> JSONResponse:
        return JSONResponse({"detail": [{"msg": str(exc), "type": "input_error"}]}, status_code=422)

    app.include_router(make_router(lambda: app.state.store, require_viewer, require_operator))
    app.include_router(routes.router)
    with TestClient(app) as c:
        yield c
    app.state.store.close()


def _import(client, csv: bytes) -> str:
    r = client.post("/api/sessions/import", headers=AS_OP, data={"rig_name": RIG.name},
                    files={"measurement": ("tip.csv", csv, "text/csv")})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_accepted_correction_is_a_new_version_and_the_session_keeps_its_own(client, tip_csv, tmp_path):
    sid = _import(client, tip_csv)
    d0 = client.get(f"/api/sessions/{sid}", headers=AS_VI).json()["rig_digest"]
    assert d0 == rig_digest(RIG)

    r = client.post(f"/api/identify/sessions/{sid}", headers=AS_VI, json={})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["method"] == "free" and res["session_rig_digest"] == d0
    upd = res["corrections"]["proposals"][0]["updates"]
    assert upd["tip.mass"] == pytest.approx(0.13, rel=0.03)

    body = {"session_id": sid, "updates": upd, "note": "from the release test"}
    assert client.post(f"/api/rig-versions/{RIG.name}", headers=AS_VI, json=body).status_code == 403
    r = client.post(f"/api/rig-versions/{RIG.name}", headers=AS_OP, json=body)
    assert r.status_code == 201, r.text
    v = r.json()
    assert v["parent"] == d0 and v["digest"] != d0 and v["current"]
    assert v["source"]["session_id"] == sid and v["updates"] == upd
    assert loads_rig(v["toml"]).tip.mass == upd["tip.mass"]
    assert "-mass = 0.1\n" in v["diff"] and f"+mass = {upd['tip.mass']}" in v["diff"]

    listing = client.get(f"/api/rig-versions/{RIG.name}", headers=AS_VI).json()
    assert listing["current"] == v["digest"]
    assert {x["digest"] for x in listing["versions"]} == {d0, v["digest"]}
    old = client.get(f"/api/rig-versions/{RIG.name}/{d0}", headers=AS_VI).json()
    assert loads_rig(old["toml"]) == RIG and not old["current"]

    # the stored session still names, and holds, the rig it ran with
    info = client.get(f"/api/sessions/{sid}", headers=AS_VI).json()
    assert info["rig_digest"] == d0 and loads_rig(info["rig_toml"]).tip.mass == RIG.tip.mass
    # and the versions are plain files under data_dir/rigs
    assert RigVersions(tmp_path / "rigs").current(RIG.name)[0].tip.mass == upd["tip.mass"]


def test_bad_requests(client, tip_csv):
    sid = _import(client, tip_csv)
    assert client.post("/api/identify/sessions/nope", headers=AS_VI, json={}).status_code == 404
    assert client.post(f"/api/identify/sessions/{sid}", json={}).status_code == 401
    r = client.post(f"/api/identify/sessions/{sid}", headers=AS_VI, json={"method": "fft"})
    assert r.status_code == 422
    r = client.post(f"/api/identify/sessions/{sid}", headers=AS_VI, json={"method": "ramp"})
    assert r.status_code == 422 and "both directions" in r.text
    r = client.post(f"/api/rig-versions/{RIG.name}", headers=AS_OP, json={"session_id": sid, "updates": {"tip.mas": 1}})
    assert r.status_code == 422 and "'tip.mas' is not a key" in r.text
    r = client.post(f"/api/rig-versions/{RIG.name}", headers=AS_OP, json={"session_id": sid, "updates": {"tip.mass": -1}})
    assert r.status_code == 422 and "tip.mass" in r.text
    assert client.get(f"/api/rig-versions/{RIG.name}/0123456789abcdef", headers=AS_VI).status_code == 404
    assert client.post("/api/rig-versions/other-rig", headers=AS_OP, json={"updates": {"tip.mass": 1}}).status_code == 404


def test_thesis_shapes_route(client):
    rows = client.get("/api/identify/thesis-shapes", headers=AS_VI, params={"rig": RIG.name}).json()
    assert len(rows) == 14 and all("model" in r for r in rows)
    assert client.get("/api/identify/thesis-shapes", headers=AS_VI, params={"rig": "x"}).status_code == 404


def test_version_store_is_content_addressed(tmp_path):
    vs = RigVersions(tmp_path)
    a = vs.add(RIG)
    assert vs.add(RIG)["created_at"] == a["created_at"]  # the same rig twice is one version
    new, meta = vs.accept(RIG, {"hub.inertia": 3e-3}, note="n")
    assert vs.current_digest(RIG.name) == meta["digest"] == rig_digest(new)
    assert [m["digest"] for m in vs.list(RIG.name)][0] == meta["digest"]
    with pytest.raises(InputError, match="rig name"):
        vs.list("../etc")


def test_a_live_session_is_analysed_on_its_scheduled_times():
    from server.routes.identify import session_record

    n = 1000
    t_sched = np.arange(n) * 1e-3
    late = np.abs(np.random.default_rng(0).normal(0, 5e-5, n))
    cols = ["t", "cycle", "period", "lateness", "torque", "theta", "eps1", "setpoint"]
    data = np.column_stack([t_sched + late, np.arange(n), np.full(n, 1e-3), late, np.zeros(n), np.zeros(n),
                            np.sin(t_sched), np.full(n, np.nan)])
    store = SimpleNamespace(read_samples=lambda sid, t0, t1: (cols, data))
    rec = session_record(store, {"id": "s1"})
    assert np.allclose(rec.t, t_sched, atol=1e-12)
    assert list(rec.columns) == ["torque", "theta", "eps1"]  # loop timing and all-NaN channels left out


def test_a_simulated_session_keeps_its_plant_clock_through_late_cycles():
    """The sim plant moves one period per cycle (drivers.sim); a loaded machine's re-anchored schedule is not its time."""
    from server.analysis_jobs import sample_times
    from server.routes.identify import session_record

    n, h = 3000, 1e-3
    sched = np.arange(n) * h
    sched[1000:] += 0.040          # the loop re-anchored twice: 40 ms, then 15 ms more, of wall clock skipped
    sched[2000:] += 0.015
    cols = ["t", "cycle", "period", "lateness", "torque", "theta", "eps1", "setpoint"]
    data = np.column_stack([sched, np.arange(n), np.full(n, h), np.zeros(n), np.zeros(n), np.zeros(n),
                            np.sin(np.arange(n) * h), np.zeros(n)])
    store = SimpleNamespace(read_samples=lambda sid, t0, t1: (cols, data))
    sim = session_record(store, {"id": "s1", "driver": "sim", "rate_hz": 1000.0})
    assert np.allclose(np.diff(sim.t), h, atol=1e-12), "uniform: the plant's time is the cycle count"
    real = session_record(store, {"id": "s2", "driver": "canopen", "rate_hz": 1000.0})
    assert np.allclose(real.t, sched), "a real rig's samples stay where the schedule put them"
    # a lost sample (a gap in the cycle count) still shows as a gap on the simulator's clock
    cyc = np.delete(np.arange(n, dtype=float), np.s_[500:520])
    t = sample_times("sim", {"t": np.zeros(len(cyc)), "cycle": cyc}, h)
    assert np.isclose(t[500] - t[499], 21 * h)
    assert np.allclose(sample_times("no-such-driver", {"t": sched, "lateness": np.zeros(n)}, h), sched)
