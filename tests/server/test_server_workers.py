"""CPU-bound work off the web process (issue 13): worker processes, and analysis jobs in them."""

from __future__ import annotations

import os
import signal
import threading

import pytest

WAIT = 600.0   # s: bounds a failure only; every wait below ends on an event


def test_a_worker_process_runs_the_task_elsewhere_and_keeps_its_errors():
    from plant.errors import RigError
    from plant.rig import loads_rig
    from server.workers import WorkerProcess

    w = WorkerProcess("test", nice=0)
    try:
        pid = w.run(os.getpid)
        assert pid == w.pid and pid != os.getpid()
        with pytest.raises(RigError) as err:          # the type and its fields come back, not just the text
            w.run(loads_rig, "[rig]\nname = 'x'\nkind = 'no-such-kind'\n", "bad.toml")
        assert err.value.key and "bad.toml" in str(err.value)
        assert w.run(os.getpid) == pid                # one process, task after task
    finally:
        w.close()


def test_a_killed_worker_fails_its_task_with_a_message_and_the_next_task_gets_a_new_one():
    import time

    from server.workers import WorkerDied, WorkerProcess

    w = WorkerProcess("test", nice=0)
    running = threading.Event()
    outcome: dict = {}

    def call():
        try:
            w.run(time.sleep, WAIT, on_start=lambda pid: (outcome.update(pid=pid), running.set()))
        except WorkerDied as exc:
            outcome["error"] = str(exc)

    t = threading.Thread(target=call)
    t.start()
    try:
        assert running.wait(WAIT)
        os.kill(outcome["pid"], signal.SIGKILL)
        t.join(WAIT)
        assert not t.is_alive()
        assert f"pid {outcome['pid']}" in outcome["error"] and "killed by SIGKILL" in outcome["error"]
        assert w.run(os.getpid) not in (outcome["pid"], os.getpid())
    finally:
        w.close()
        t.join(WAIT)


@pytest.fixture(scope="module")
def store_and_session(tmp_path_factory):
    from plant.excitation import excitation
    from plant.rig import builtin_rig_path, load_rig
    from plant.simulate import simulate
    from sessions.importer import import_measurement
    from sessions.store import SessionStore

    rig = load_rig("flexarm-default")
    rec = simulate(rig, excitation(rig, "pulses", 6.0), 6.0, ["modal_damping:ratio=0.015"], seed=5)
    store = SessionStore.from_url(None, tmp_path_factory.mktemp("workers"))
    sid = import_measurement(store, builtin_rig_path("flexarm-default").read_bytes(), rec.to_csv_text())
    yield store, sid
    store.close()


def test_an_analysis_job_runs_in_a_worker_process_and_a_killed_one_fails_with_a_message(store_and_session):
    from server.analysis_jobs import AnalysisJobs

    store, sid = store_and_session
    jobs = AnalysisJobs(lambda: store)
    try:
        first = jobs.start(sid, keep=True)
        assert first.started.wait(WAIT)        # a worker process holds it (the analysis takes seconds)
        killed = first.worker_pid
        assert killed not in (None, os.getpid())
        os.kill(killed, signal.SIGKILL)
        assert first.ended.wait(WAIT)
        assert first.state == "failed", first.view()
        assert f"worker process (pid {killed}) ended" in first.error and "SIGKILL" in first.error
        assert "start the analysis again" in first.error
        assert store.get_session(sid)["analyses"] == []             # nothing half-stored

        again = jobs.start(sid, keep=True)                           # a fresh worker takes the next job
        assert again.ended.wait(WAIT)
        assert again.state == "done", again.view()
        assert again.worker_pid not in (None, killed, os.getpid())
        assert again.view()["worker_pid"] == again.worker_pid
        assert again.result["verdict"] == ["modal_damping"] and again.analysis_id is not None
        assert [a["id"] for a in store.get_session(sid)["analyses"]] == [again.analysis_id]
        # the whole result came back for the curves and switches: the final model, not the nominal
        res = jobs.result_for(sid)
        assert [f.sig.id for f in res.discovery.verdict] == ["modal_damping"]
        assert res.discovery.final is not res.discovery.baseline
    finally:
        jobs.close()


def test_imports_and_identifications_run_in_worker_processes_and_keep_their_answers(tmp_path):
    from fastapi.testclient import TestClient

    from plant.excitation import excitation
    from plant.rig import builtin_rig_path, load_rig
    from plant.simulate import simulate
    from server.app import create_app
    from srvhelp import OP, VI, controllers, make_settings

    rig = load_rig("flexarm-default")
    csv = simulate(rig, excitation(rig, "pulses", 3.0), 3.0, [], seed=2).to_csv_text()
    app = create_app(make_settings(tmp_path), controllers=controllers(), warm_loop=False)
    with TestClient(app) as c:
        bad = c.post("/api/sessions/import", headers=OP, data={"rig_name": "flexarm-default"},
                     files={"measurement": ("bad.csv", csv.replace("\n", "\nnot,a,number\n", 1))})
        assert bad.status_code == 422, bad.text
        detail = bad.json()["detail"][0]
        assert detail["loc"] == ["body", "measurement"] and "bad.csv" in detail["msg"]   # the parser's words
        imports = c.app.state.imports.requests.worker
        assert imports.pid not in (None, os.getpid())
        r = c.post("/api/sessions/import", headers=OP, files={"measurement": ("m.csv", csv),
                                                              "rig": ("r.toml", builtin_rig_path("flexarm-default").read_bytes())})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert c.get(f"/api/sessions/{sid}", headers=VI).json()["kind"] == "imported"
        # 3 s of pulses hold no free vibration to identify: the worker's InputError is still a 422 naming its key
        out = c.post(f"/api/identify/sessions/{sid}", headers=VI, json={})
        assert out.status_code == 422, out.text
        assert out.json()["detail"][0]["type"] == "input_error" and out.json()["detail"][0]["loc"][1]
        assert c.app.state.identify.worker.pid not in (None, os.getpid(), imports.pid)


def test_the_estop_endpoint_is_a_process_of_its_own(client):
    from srvhelp import VI

    es = client.app.state.estop_server
    assert es.pid not in (None, os.getpid())
    st = client.get("/api/status", headers=VI).json()["estop_endpoint"]
    assert st["port"] == es.port and st["scheduler"] in ("SCHED_FIFO 1", "SCHED_OTHER") and st["alive"] is True
