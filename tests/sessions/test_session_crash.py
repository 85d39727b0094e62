"""Crash safety: a process recording at 1 kHz is killed with SIGKILL; what it spooled survives.

The child (``crash_child.py``) runs a paced 1 kHz loop of a simulated arm into
a Recorder. After ~2 s of ticks it gets SIGKILL. Reopened, the session is
unfinished until start-up (``mark_unfinished_crashed``) stores what the
child's spool holds and marks it ``crashed``; every chunk decodes and passes
its checksum; the stored ticks are the first M the child produced, with no
hole, the same physics values as a re-run of the same seed, and M is at most
one second short of what the child had appended. In the ``store-locked``
case the database is write-locked by another connection for the child's
whole life, so nothing reaches it but through the spool at the next start.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import telemetry
from plant.rig import load_rig
from plant.simulate import Stepper
from sessions.store import SessionStore
from sessiondata import HeldLock

HERE = Path(__file__).parent
RIG = load_rig("flexarm-default")
NAMES = telemetry.names(RIG.kind)
COL = telemetry.index(RIG.kind)
KILL_AFTER_TICKS = 2000


def expected_physics(n: int, seed: int) -> np.ndarray:
    """torque, theta, theta_dot, eps1..3 of the first n ticks, recomputed as the child did."""
    sys.path.insert(0, str(HERE))
    from crash_child import inputs

    U = inputs(RIG, seed)
    s = Stepper(RIG, rng=np.random.default_rng(seed))
    out = np.empty((n, 6))
    for k in range(n):
        y = s.measure()
        out[k, 0], out[k, 1:] = U[k], y
        s.apply(U[k])
    return out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("stall", [False, True], ids=["store-ok", "store-locked"])
def test_sigkill_while_recording_loses_at_most_a_second(backend, tmp_path, stall):
    url, data_dir = backend
    lock = HeldLock(url, data_dir / "armlab.db") if stall else None
    seed = 7
    progress = tmp_path / "progress"
    np.zeros(1, np.int64).tofile(progress)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    child = subprocess.Popen([sys.executable, str(HERE / "crash_child.py"), url or "", str(data_dir),
                              str(progress), str(seed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             env=env, text=True)
    try:
        sid = child.stdout.readline().strip()
        assert len(sid) == 32, f"child did not start: {child.stderr.read() if child.poll() is not None else ''}"
        if lock is not None:
            lock.__enter__()
        ticks = np.memmap(progress, dtype=np.int64, mode="r", shape=(1,))
        while ticks[0] < KILL_AFTER_TICKS:
            assert child.poll() is None, child.stderr.read()
            time.sleep(0.01)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if lock is not None:
            lock.__exit__()
    assert child.returncode == -signal.SIGKILL
    appended = int(ticks[0])          # ticks the child had handed to the recorder when it died

    store = SessionStore.from_url(url, data_dir)
    try:
        before = store.get_session(sid)
        assert before["end_reason"] is None
        assert store.mark_unfinished_crashed() == [sid]
        s = store.get_session(sid)
        assert s["end_reason"] == "crashed" and s["ended_at"] is not None
        counts = store.verify(sid)            # every chunk decodes, checksums match, time increases
        names, X = store.read_samples(sid)
        assert names == NAMES and counts["samples"] == len(X)
        m = len(X)
        print(f"appended {appended}, in the store before recovery {before['n_samples']}, stored {m}, "
              f"lost {appended - m}")
        if stall:
            assert before["n_samples"] < m     # the recovered part came from the spool
        assert appended - m <= int(RIG.sampling.rate), f"lost {appended - m} ticks, more than one second"
        assert m >= KILL_AFTER_TICKS - int(RIG.sampling.rate)
        assert s["gaps"] == []                               # nothing was dropped on the way
        assert np.array_equal(X[:, COL["cycle"]], np.arange(m))  # the first m ticks, no hole
        assert np.all(np.diff(X[:, COL["t"]]) > 0)
        got = X[:, [COL[c] for c in ("torque", "theta", "theta_dot", "eps1", "eps2", "eps3")]]
        assert np.array_equal(got, expected_physics(m, seed))  # the very values the child measured
    finally:
        store.close()


# --------------------------------------------------------------------------- the real server
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(180)
def test_sigkill_of_the_real_server_while_recording(tmp_path):
    """``server.app`` under uvicorn records an experiment; SIGKILL; restart semantics as above.

    The server owns the loop clock, so the bound on what was lost uses the
    loop's cycle counter read from ``/api/status`` just before the kill plus
    the cycles that can have run between that request and the kill.
    """
    pytest.importorskip("server.app", reason="the lab server (issue 5) is not present")
    httpx = pytest.importorskip("httpx")
    port = _free_port()
    token = "operator-token-crash-test"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
               ARMLAB_OPERATOR_TOKEN=token, ARMLAB_VIEWER_TOKEN="viewer-token-crash-test")
    env.pop("ARMLAB_DATABASE_URL", None)
    proc = subprocess.Popen([sys.executable, str(HERE / "server_child.py"), str(port), str(tmp_path), ""],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)   # its loop process joins this group, so cleanup reaches it
    base, auth = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {token}"}
    try:
        with httpx.Client(base_url=base, headers=auth, timeout=30) as c:
            while True:
                assert proc.poll() is None, proc.stderr.read()
                try:
                    if c.get("/api/health").status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.05)
            names = ["pd", "zero"]
            r = None
            for name in names:
                r = c.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": name})
                if r.status_code == 201:
                    break
            assert r.status_code == 201, r.text
            while True:
                t_req = time.monotonic()
                (exp,) = c.get("/api/status").json()["experiments"]
                if (exp["loop"]["cycles"] or 0) >= KILL_AFTER_TICKS:
                    break
                time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(30)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)   # the web process and the loop process it spawned
        except ProcessLookupError:
            pass
        proc.wait()
    sid = exp["session_id"]
    ran_at_most = exp["loop"]["cycles"] + int((t_kill - t_req) * RIG.sampling.rate) + 1

    store = SessionStore.from_url(None, tmp_path)
    try:
        assert store.get_session(sid)["end_reason"] is None
        assert store.mark_unfinished_crashed() == [sid]
        s = store.get_session(sid)
        assert s["end_reason"] == "crashed" and s["kind"] == "live" and s["rig"] == "flexarm-default"
        assert store.verify(sid)["samples"] == s["n_samples"]
        names, X = store.read_samples(sid)
        assert names == NAMES
        m = len(X)
        print(f"loop ran at most {ran_at_most} cycles, stored {m}")
        assert m >= ran_at_most - int(RIG.sampling.rate), f"lost more than one second: {ran_at_most - m} ticks"
        assert np.array_equal(X[:, COL["cycle"]], np.arange(m)) and s["gaps"] == []
    finally:
        store.close()
