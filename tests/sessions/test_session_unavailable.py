"""PostgreSQL goes away during a recording: the store says why, recording spools, nothing is lost.

The database is a fresh ``armlab_drop_<random>`` made for the test; it is
dropped (``DROP DATABASE … WITH (FORCE)``, which cuts every connection) and
created again (empty) while ticks keep coming. Afterwards the store has
recreated the tables (migrations) and refilled the session from the spool:
every tick exactly once.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import telemetry
from sessions.recorder import Recorder
from sessions.store import SessionStore, StoreUnavailable
from sessiondata import create_database, drop_database, live_meta, ticks

pytestmark = pytest.mark.postgres

NAMES = telemetry.names("flexible_arm")
CYCLE = NAMES.index("cycle")


def wait_for(pred, timeout=60.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"{what} not reached within {timeout} s"
        time.sleep(0.02)


@pytest.mark.timeout(180)
def test_dropping_and_recreating_the_database_during_a_recording_loses_nothing(fresh_pg_database, tmp_path):
    url = fresh_pg_database
    st = SessionStore.from_url(url, tmp_path, retry_seconds=0.2)
    try:
        X = ticks("flexible_arm", 4.0)
        sid = st.create_session(live_meta())
        rec = Recorder(st, sid, NAMES).start()
        rec.append(X[:1000])
        wait_for(lambda: rec.stats.written == 1000, what="the first second stored")

        drop_database(url)
        rec.append(X[1000:2000])                   # the loop side carries on
        wait_for(lambda: not st.available, what="the store noticing")
        h = st.health()
        assert h["ok"] is False and h["backend"] == "postgresql" and h["since"]
        assert "cannot connect" in h["reason"] or "connection lost" in h["reason"], h
        with pytest.raises(StoreUnavailable, match="cannot connect|connection lost"):
            st.list_sessions()
        rec.append(X[2000:3000])
        wait_for(lambda: rec.stats.spooled_chunks >= 20, what="chunks waiting in the spool")
        assert st.health()["spooled_chunks"] == rec.stats.spooled_chunks

        create_database(url)                       # back, but empty
        wait_for(lambda: st.available, what="the store reconnecting")
        rec.append(X[3000:])
        assert rec.close("stopped") is True
        st_ = rec.stats
        print(f"after the drop: {st_}")
        assert (st_.appended, st_.written, st_.dropped, st_.queued_chunks) == (4000, 4000, 0, 0)
        s = st.get_session(sid)
        assert s["end_reason"] == "stopped" and s["n_samples"] == 4000 and s["gaps"] == []
        assert s["rig"] == "flexarm-default" and s["channels"] == NAMES     # the row, recreated from the spool
        Y = st.read_samples(sid)[1]
        assert np.array_equal(Y[:, CYCLE], np.arange(4000))               # every tick once
        assert np.array_equal(Y, X, equal_nan=True)
        assert st.verify(sid) == {"chunks": 40, "samples": 4000}
        assert not rec.spool_path.exists()
    finally:
        st.close()


@pytest.mark.timeout(120)
def test_a_store_opened_while_the_database_is_missing_waits_for_it(fresh_pg_database, tmp_path):
    url = fresh_pg_database
    drop_database(url)
    with pytest.raises(StoreUnavailable, match="cannot connect"):
        SessionStore.from_url(url, tmp_path)           # the CLI: a one-line reason
    st = SessionStore.from_url(url, tmp_path, allow_unavailable=True, retry_seconds=0.2)   # the server
    try:
        assert st.health()["ok"] is False and "does not exist" in st.health()["reason"]
        with pytest.raises(StoreUnavailable):
            st.mark_unfinished_crashed()
        create_database(url)
        wait_for(lambda: st.available, what="the store reconnecting")
        sid = st.create_session(live_meta())
        assert st.get_session(sid)["n_samples"] == 0
    finally:
        st.close()


# --------------------------------------------------------------------------- the served app
sys.path.insert(0, str(Path(__file__).parents[1] / "server"))


@pytest.mark.timeout(300)
def test_a_served_recording_survives_the_database_being_dropped_and_recreated(fresh_pg_database, tmp_path):
    from fastapi.testclient import TestClient
    from srvhelp import VI, controllers, make_settings, start, stop_all

    from server.app import create_app

    url = fresh_pg_database
    app = create_app(make_settings(tmp_path, database_url=url), controllers=controllers(), warm_loop=False)
    with TestClient(app) as client:
        eid = start(client)
        try:
            sid = client.get(f"/api/experiments/{eid}", headers=VI).json()["session_id"]
            (rec,) = [c.recorder for c in app.state.manager.experiments[eid].consumers if hasattr(c, "recorder")]
            wait_for(lambda: client.get(f"/api/sessions/{sid}", headers=VI).json()["n_samples"] >= 500,
                     what="half a second recorded")
            assert client.get("/api/status", headers=VI).json()["store"]["ok"] is True

            drop_database(url)
            wait_for(lambda: client.get("/api/status", headers=VI).json()["store"]["ok"] is False,
                     what="/api/status telling the store is gone")
            store = client.get("/api/status", headers=VI).json()["store"]
            assert store["backend"] == "postgresql" and store["reason"] and store["since"]
            for path in ("/api/sessions", f"/api/sessions/{sid}", f"/api/sessions/{sid}/samples"):
                r = client.get(path, headers=VI)
                assert r.status_code == 503, (path, r.status_code, r.text)
                assert r.json()["detail"].startswith("the session store is unavailable: ")
                assert r.json()["store"]["ok"] is False
            exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
            assert exp["state"] == "running"                           # the loop goes on
            wait_for(lambda: client.get("/api/status", headers=VI).json()["store"]["spooled_chunks"] >= 10,
                     what="a second of chunks spooled")

            create_database(url)
            wait_for(lambda: client.get("/api/status", headers=VI).json()["store"]["ok"] is True,
                     what="the store back")
            wait_for(lambda: client.get(f"/api/sessions/{sid}", headers=VI).status_code == 200,
                     what="the session readable again")
        finally:
            stop_all(client)
        wait_for(lambda: client.get(f"/api/sessions/{sid}", headers=VI).json()["end_reason"] is not None,
                 what="the session closed")
        info = client.get(f"/api/sessions/{sid}", headers=VI).json()
        n = info["n_samples"]
        st = rec.stats
        print(f"served: {n} samples stored, recorder {st}, gaps {info['gaps']}")
        assert info["end_reason"] == "stopped"
        # what reached the recorder is stored, each tick once; nothing was lost on the way to the store
        assert (st.appended, st.written, st.dropped, st.queued_chunks) == (n, n, 0, 0)
        # ticks that never reached the recorder (a 'source' gap: the web process fell behind the ring,
        # which is the web side's to fix) are counted as such, and the only loss there is
        assert {g["reason"] for g in info["gaps"]} <= {"source"}
        assert info["samples_lost"] == st.missing_upstream
        r = client.get(f"/api/sessions/{sid}/samples", params={"channels": "cycle"}, headers=VI).json()
        assert r["n"] == n
        store = app.state.store
        cyc = store.read_samples(sid)[1][:, 1].astype(np.int64)
        assert np.all(np.diff(cyc) > 0)                                # no tick twice
        missing = set()
        for g in info["gaps"]:
            missing |= set(range(g["cycle_from"], g["cycle_to"] + 1))
        assert missing.isdisjoint(cyc.tolist()) and missing | set(cyc.tolist()) == set(range(int(cyc[-1]) + 1))
        assert store.verify(sid)["samples"] == n
        assert client.get("/api/status", headers=VI).json()["store"]["spooled_chunks"] == 0


@pytest.mark.timeout(300)
def test_an_experiment_started_while_the_database_is_away_is_recorded_when_it_returns(fresh_pg_database, tmp_path):
    """The session row itself comes from the spool: nothing of a run started mid-outage is lost."""
    from fastapi.testclient import TestClient
    from srvhelp import VI, controllers, make_settings, start, stop_all

    from server.app import create_app

    url = fresh_pg_database
    app = create_app(make_settings(tmp_path, database_url=url), controllers=controllers(), warm_loop=False)
    with TestClient(app) as client:
        drop_database(url)
        # an idle store learns it is gone on its next use
        wait_for(lambda: client.get("/api/sessions", headers=VI).status_code == 503, what="sessions answering 503")
        assert client.get("/api/status", headers=VI).json()["store"]["ok"] is False
        eid = start(client)
        try:
            sid = client.get(f"/api/experiments/{eid}", headers=VI).json()["session_id"]
            assert sid, "the experiment is recorded although the store is away"
            (rec,) = [c.recorder for c in app.state.manager.experiments[eid].consumers if hasattr(c, "recorder")]
            wait_for(lambda: rec.stats.appended >= 500, what="half a second taken by the recorder")
            assert client.get(f"/api/sessions/{sid}", headers=VI).status_code == 503
            create_database(url)
            wait_for(lambda: client.get(f"/api/sessions/{sid}", headers=VI).status_code == 200,
                     what="the session created from the spool")
        finally:
            stop_all(client)
        wait_for(lambda: client.get(f"/api/sessions/{sid}", headers=VI).json()["end_reason"] is not None,
                 what="the session closed")
        info = client.get(f"/api/sessions/{sid}", headers=VI).json()
        st = rec.stats
        assert info["end_reason"] == "stopped" and info["rig"] == "flexarm-default"
        assert (st.appended, st.written, st.dropped) == (info["n_samples"], info["n_samples"], 0)
        cyc = app.state.store.read_samples(sid)[1][:, 1].astype(np.int64)
        assert np.all(np.diff(cyc) > 0)
