"""Benchmark: session recording, loop cost of recording, and downloads (issue 6, "Benchmark").

Three measurements, one JSON object on stdout (progress on stderr):

* ``write_samples_per_s_sqlite`` / ``_postgres``: sustained rate of the real
  write path. A :class:`sessions.recorder.Recorder` (16 channels, 100 ms
  chunks, default codec) is fed 10 minutes of 1 kHz ticks (600 000 rows, in
  blocks of 20 as the server's pump delivers them) as fast as it takes them,
  with a budget large enough that nothing is dropped; the rate is rows
  committed per second from the first append to the end of ``close()``.
  PostgreSQL is 127.0.0.1:5432/test (``$ARMLAB_BENCH_DATABASE_URL``), in a
  scratch schema dropped afterwards; ``null`` with a note if it does not answer.
* ``loop_p99_idle_us`` / ``loop_p99_recording_us``: p99 of the period error
  |period − 1 ms| (µs) of the real server's loop (bench/loop.py's server: the
  loop process with the sim driver and the LQR controller, no clients) with
  session recording off and on, runs alternating, every cycle pooled;
  ``loop_recording_cost_p99`` is their ratio − 1.
* ``paced_*``: the same question for a bare 1 kHz paced loop (sleep, then spin to each deadline) in a
  subprocess, stepping the simulated arm, under SCHED_FIFO where the OS
  grants it (as the server's loop process; ``--no-realtime`` to compare), in
  the server's layout: the loop
  appends each tick to the shared-memory tick ring (``server.ring``) and this
  process reads the ring every 20 ms, as the server's pump does, with the
  recorder off (idle) and on. ``loop_p99_recording_same_process_us`` puts
  the recorder inside the loop's process instead (its writer thread then
  shares the GIL: the layout the server avoids), for comparison. Runs
  alternate to spread the machine's load evenly; p50 and the period-error
  p99 (|period − 1 ms|) are reported too.
* ``download_s`` / ``download_peak_mb``: a 10-minute 1 kHz session (600 000
  ticks × 19 channels) downloaded over HTTP from a uvicorn server running
  the real router, streamed to nowhere by an httpx client in this process.
  ``download_s`` is the slowest format of csv, parquet and mat;
  ``download_peak_mb`` is the largest rise of the server process's peak RSS
  (``VmHWM``, reset before each download) during one download. The same for
  a 1-minute session shows the memory does not depend on the length.

Goals: ≥ 200k samples/s, recording costs the loop ≤ 5 % at p99, a 10-minute
download in ≤ 3 s with memory independent of length.

Run: ``.venv/bin/python bench/sessions.py [--loop-seconds S] [--loop-rounds N] [--no-realtime]
[--skip-postgres]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# run as a script, this file's folder comes first on sys.path, and this file is
# named like the package it measures: put the repository first instead
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]
PG_URL = os.environ.get("ARMLAB_BENCH_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
RATE = 1000.0
TEN_MINUTES = 600_000


def log(*a) -> None:
    print(*a, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- data
def base_ticks(seconds: float = 20.0) -> np.ndarray:
    """Tick rows of the flexible arm (drivers.telemetry layout) from a simulated chirp."""
    from drivers import telemetry
    from plant.excitation import excitation
    from plant.rig import load_rig
    from plant.simulate import simulate

    rig = load_rig("flexarm-default")
    rec = simulate(rig, excitation(rig, "chirp", seconds, amplitude=0.05), seconds, seed=1)
    names = telemetry.names(rig.kind)
    c = telemetry.index(rig.kind)
    rng = np.random.default_rng(0)
    X = np.zeros((rec.n, len(names)))
    for k in rec.columns:
        if k in c:
            X[:, c[k]] = rec[k]
    late = np.abs(rng.normal(0, 3e-5, rec.n))
    X[:, c["lateness"]] = late
    X[:, c["period"]] = 1e-3 + np.r_[0.0, np.diff(late)]
    X[:, c["setpoint"]] = 0.3
    for k in ("theta_hat", "q1_hat", "q2_hat", "theta_dot_hat", "q1_dot_hat", "q2_dot_hat"):
        base = k[:-4]
        X[:, c[k]] = (rec[base] if base in rec else 0.0) + rng.normal(0, 1e-4, rec.n)
    return X


def tiled(base: np.ndarray, n: int) -> np.ndarray:
    X = np.resize(base, (n, base.shape[1]))
    X[:, 1] = np.arange(n)                                # cycle
    X[:, 0] = np.arange(n) / RATE + X[:, 3]               # t: scheduled + lateness, as the loop stamps it
    return X


# --------------------------------------------------------------------------- write rate
def pg_store():
    """A store in a scratch PostgreSQL schema, and a function that drops it (or None, why)."""
    import sqlalchemy as sa

    from sessions.store import SessionStore

    schema = f"armlab_bench_{uuid.uuid4().hex[:10]}"
    try:
        admin = sa.create_engine(PG_URL, connect_args={"connect_timeout": 3})
        with admin.begin() as c:
            c.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
    except Exception as exc:   # no server: reported, not fatal
        return None, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    url = sa.make_url(PG_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    store = SessionStore.from_url(url.render_as_string(hide_password=False), None)

    def drop():
        store.close()
        with admin.begin() as c:
            c.exec_driver_sql(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
        admin.dispose()

    return (store, drop), None


def write_rate(store, X: np.ndarray, codec: str | None = None) -> float:
    from sessions.recorder import Recorder

    names = ["t", "cycle"] + [f"c{i}" for i in range(X.shape[1] - 2)]
    sid = store.create_session({"kind": "live", "rig": "bench"})
    kw = {"codec": codec} if codec else {}
    rec = Recorder(store, sid, names, rate_hz=RATE, max_queue_chunks=10**6, **kw).start()
    t0 = time.perf_counter()
    for i in range(0, len(X), 20):
        rec.append(X[i:i + 20])
    rec.close("stopped")
    dt = time.perf_counter() - t0
    st = rec.stats
    assert st.written == len(X) and st.dropped == 0, st
    assert store.get_session(sid)["n_samples"] == len(X)
    return len(X) / dt


# --------------------------------------------------------------------------- loop cost
LOOP_CHILD = r"""
import json, os, sys, tempfile, time
import numpy as np
from drivers import telemetry
from plant.rig import load_rig
from plant.simulate import Stepper
from sessions.recorder import Recorder
from sessions.store import SessionStore

seconds, record = float(sys.argv[1]), sys.argv[2] == "1"
policy = "SCHED_OTHER"
if os.environ.get("ARMLAB_BENCH_REALTIME", "1") == "1":
    try:                              # as the server's loop process (server/process.py)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        policy = "SCHED_FIFO"
    except (OSError, AttributeError):
        pass
ring = None
if len(sys.argv) > 3:                 # the server's layout: ticks out through the shared-memory ring
    from server.ring import TickRing
    ring = TickRing.attach(sys.argv[3])
rig = load_rig("flexarm-default")
names = telemetry.names(rig.kind)
c = telemetry.index(rig.kind)
st = Stepper(rig, rng=np.random.default_rng(1))
rec = None
if record:
    store = SessionStore.from_url(None, tempfile.mkdtemp(prefix="armlab-bench-"))
    sid = store.create_session({"kind": "live", "rig": rig.name})
    rec = Recorder(store, sid, names, rate_hz=1000.0).start()
row = np.full(len(names), np.nan)
n = int(seconds * 1000)
starts = np.empty(n)
h = 1e-3
for _ in range(200):              # warm the kernel and the recorder before timing
    st.measure(); st.apply(0.01)
t0 = deadline = time.monotonic()
for k in range(n):
    start = time.monotonic()
    starts[k] = start
    y = st.measure()
    row[0], row[1], row[2], row[3] = start - t0, k, h, start - deadline
    row[c["torque"]] = 0.01
    row[c["theta"]], row[c["theta_dot"]] = y[0], y[1]
    row[c["eps1"]:c["eps3"] + 1] = y[2:5]
    st.apply(0.01)
    if rec is not None:
        rec.append(row)
    if ring is not None:
        ring.append(row)
    deadline += h
    while (left := deadline - time.monotonic()) > 0:
        if left > 3e-4:
            time.sleep(left - 2e-4)
dropped = 0
if rec is not None:
    rec.close("stopped")
    dropped = rec.stats.dropped
print(json.dumps({"periods": np.diff(starts).tolist(), "dropped": dropped, "policy": policy}))
if ring is not None:
    ring.close()
"""


def _loop_run(seconds: float, record_here: bool, ring_name: str | None = None) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba")))
    args = [sys.executable, "-c", LOOP_CHILD, str(seconds), "1" if record_here else "0"]
    if ring_name:
        args.append(ring_name)
    r = subprocess.run(args, capture_output=True, text=True, env=env, cwd=ROOT)
    if r.returncode:
        raise RuntimeError(f"loop child failed: {r.stderr[-3000:]}")
    return json.loads(r.stdout)


def _loop_via_ring(seconds: float, record: bool) -> dict:
    """The server's layout: the loop appends to the tick ring; this process reads it every 20 ms
    (as ``server/experiments.py``'s pump) and, with ``record``, feeds a Recorder."""
    import threading

    from drivers import telemetry
    from server.ring import TickRing
    from sessions.recorder import Recorder
    from sessions.store import SessionStore

    names = telemetry.names("flexible_arm")
    ring = TickRing.create(len(names), 1 << 15)
    with tempfile.TemporaryDirectory(prefix="armlab-bench-") as d:
        store = SessionStore.from_url(None, d)
        rec = None
        if record:
            sid = store.create_session({"kind": "live", "rig": "flexarm-default"})
            rec = Recorder(store, sid, names, rate_hz=RATE).start()
        done = threading.Event()
        lost = [0]

        def pump():
            reader = ring.reader(from_start=True)
            while True:
                last = done.is_set()
                rows, _, dropped = reader.read()
                lost[0] += dropped
                if len(rows) and rec is not None:
                    rec.append(rows)
                if last:
                    return
                time.sleep(0.02)

        th = threading.Thread(target=pump)
        th.start()
        try:
            out = _loop_run(seconds, False, ring.name)
        finally:
            done.set()
            th.join()
            if rec is not None:
                rec.close("stopped")
            store.close()
            ring.close()
            ring.unlink()
    out["dropped"] = lost[0] + (rec.stats.dropped if rec is not None else 0)
    return out


def server_loop_cost(seconds: float, rounds: int) -> dict:
    """The real server's loop (bench/loop.py's server: uvicorn, the loop process, the sim driver,
    no clients) with session recording off and on, alternating; p99 of |period − 1 ms| over every
    cycle of each run, pooled."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_loop", ROOT / "bench" / "loop.py")
    bl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bl)
    errs: dict[str, list] = {"idle": [], "recording": []}
    runs: dict[str, list] = {"idle": [], "recording": []}
    with tempfile.TemporaryDirectory(prefix="armlab-bench-srv-") as d:
        for r in range(rounds):
            for mode in ("idle", "recording"):
                log(f"server loop: round {r + 1}/{rounds}, {mode}, {seconds:g} s")
                out = bl.with_server(Path(d) / f"{mode}{r}", mode == "recording",
                                     lambda base, port, td: bl.run_phase(base, port, seconds, 0, td, keep_errors=True))
                errs[mode].append(out.pop("errors_us"))
                runs[mode].append(round(out["p99_us"], 1))
    pooled = {m: float(np.percentile(np.concatenate(v), 99)) for m, v in errs.items()}
    return {"loop_p99_idle_us": round(pooled["idle"], 1), "loop_p99_recording_us": round(pooled["recording"], 1),
            "loop_p99_runs_us": runs, "loop_server_seconds_each": seconds * rounds,
            "loop_recording_cost_p99": round(pooled["recording"] / pooled["idle"] - 1, 4)}


def loop_cost(seconds: float, rounds: int) -> dict:
    modes = ("idle", "recording", "same_process")
    periods: dict[str, list] = {m: [] for m in modes}
    dropped = {m: 0 for m in modes}
    policies = set()
    for r in range(rounds):
        for mode in modes:
            log(f"loop: round {r + 1}/{rounds}, {mode}, {seconds:g} s")
            d = _loop_run(seconds, True) if mode == "same_process" else _loop_via_ring(seconds, mode == "recording")
            periods[mode] += d["periods"]
            dropped[mode] += d["dropped"]
            policies.add(d["policy"])
    p = {m: np.asarray(v) * 1e6 for m, v in periods.items()}

    def p99(a):
        return round(float(np.percentile(a, 99)), 1)

    out = {}
    for m in modes:
        out[f"paced_period_p99_{m}_us"] = p99(p[m])
        out[f"paced_period_error_p99_{m}_us"] = p99(np.abs(p[m] - 1000.0))
    idle = out["paced_period_error_p99_idle_us"]
    out.update(paced_recording_cost_p99=round(out["paced_period_error_p99_recording_us"] / idle - 1, 4),
               paced_recording_cost_p99_same_process=round(out["paced_period_error_p99_same_process_us"] / idle - 1, 4),
               paced_seconds_each=seconds * rounds, paced_dropped_samples=dropped, paced_policy=sorted(policies))
    return out


# --------------------------------------------------------------------------- downloads
SERVER_CHILD = r"""
import sys
import uvicorn
from fastapi import FastAPI
from sessions.api import make_router
from sessions.store import SessionStore

store = SessionStore.from_url(None, sys.argv[2])
app = FastAPI()
app.include_router(make_router(store, lambda: "viewer", lambda: "operator"))
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning")
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hwm_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise RuntimeError("no VmHWM")


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def downloads(base: np.ndarray) -> dict:
    import httpx

    from drivers import telemetry
    from plant.rig import dumps_rig, load_rig, rig_digest
    from sessions.store import SessionStore, encode_block

    data_dir = tempfile.mkdtemp(prefix="armlab-bench-")
    store = SessionStore.from_url(None, data_dir)
    rig = load_rig("flexarm-default")
    ids = {}
    for label, n in (("1min", 60_000), ("10min", TEN_MINUTES)):
        X = tiled(base, n)
        sid = store.create_session({"kind": "live", "rig": rig.name, "rig_toml": dumps_rig(rig),
                                    "rig_digest": rig_digest(rig)})
        store.set_channels(sid, telemetry.names(rig.kind), RATE)
        for i in range(0, n, 64 * 100):     # 100-row chunks, as the recorder writes them
            store.write_batch(sid, [encode_block(k, X[j:j + 100]) for k, j in
                                    enumerate(range(i, min(n, i + 6400), 100), start=i // 100)])
        store.close_session(sid, "stopped")
        ids[label] = sid
    store.close()
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-c", SERVER_CHILD, str(port), data_dir], cwd=ROOT,
                              stderr=subprocess.PIPE, text=True)
    out: dict = {"download_s_by_format": {}, "download_mb_by_format": {}, "download_peak_mb_by_format": {}}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120) as c:
            while True:
                if server.poll() is not None:
                    raise RuntimeError(server.stderr.read())
                try:
                    c.get("/api/sessions")
                    break
                except httpx.TransportError:
                    time.sleep(0.05)
            for fmt in ("csv", "parquet", "mat"):   # warm up: imports (pyarrow) and first-use allocations
                with c.stream("GET", f"/api/sessions/{ids['1min']}/download", params={"format": fmt}) as r:
                    for _ in r.iter_bytes(1 << 20):
                        pass
            for label, sid in ids.items():
                for fmt in ("csv", "parquet", "mat"):
                    Path(f"/proc/{server.pid}/clear_refs").write_text("5")   # VmHWM := VmRSS
                    rss0 = _rss_kb(server.pid)
                    t0 = time.perf_counter()
                    size = 0
                    with c.stream("GET", f"/api/sessions/{sid}/download", params={"format": fmt}) as r:
                        r.raise_for_status()
                        for piece in r.iter_bytes(1 << 20):
                            size += len(piece)
                    dt = time.perf_counter() - t0
                    peak = (_hwm_kb(server.pid) - rss0) / 1024
                    key = f"{fmt}_{label}"
                    out["download_s_by_format"][key] = round(dt, 3)
                    out["download_mb_by_format"][key] = round(size / 2**20, 1)
                    out["download_peak_mb_by_format"][key] = round(peak, 1)
                    log(f"download {key}: {dt:.2f} s, {size / 2**20:.0f} MiB, server peak +{peak:.1f} MiB")
    finally:
        server.terminate()
        server.wait(30)
    ten = {k: v for k, v in out["download_s_by_format"].items() if k.endswith("10min")}
    out["download_s"] = max(ten.values())
    out["download_peak_mb"] = max(v for k, v in out["download_peak_mb_by_format"].items() if k.endswith("10min"))
    out["download_peak_mb_1min"] = max(v for k, v in out["download_peak_mb_by_format"].items()
                                       if k.endswith("1min"))
    return out


# --------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loop-seconds", type=float, default=15.0, help="per run of the server's loop")
    ap.add_argument("--loop-rounds", type=int, default=2, help="rounds of idle / recording server runs")
    ap.add_argument("--paced-seconds", type=float, default=5.0, help="per run of the paced loop")
    ap.add_argument("--paced-rounds", type=int, default=4, help="rounds of idle / recording / same-process paced runs")
    ap.add_argument("--no-realtime", action="store_true", help="run the loop without SCHED_FIFO")
    ap.add_argument("--skip-postgres", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    from sessions.store import SessionStore

    log("data: simulating 20 s of ticks")
    base = base_ticks()
    X16 = tiled(base, TEN_MINUTES)[:, :16]
    result: dict = {"load_average_start": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="armlab-bench-") as d:
        st = SessionStore.from_url(None, d)
        result["write_samples_per_s_sqlite"] = round(write_rate(st, X16))
        result["write_samples_per_s_sqlite_zlib"] = round(write_rate(st, X16, "zlib"))
        st.close()
    log(f"sqlite: {result['write_samples_per_s_sqlite']} samples/s")
    result["write_samples_per_s_postgres"] = None
    if not args.skip_postgres:
        got, why = pg_store()
        if got is None:
            result["postgres_note"] = f"no PostgreSQL: {why}"
        else:
            st, drop = got
            try:
                result["write_samples_per_s_postgres"] = round(write_rate(st, X16))
                result["write_samples_per_s_postgres_zlib"] = round(write_rate(st, X16, "zlib"))
            finally:
                drop()
            log(f"postgres: {result['write_samples_per_s_postgres']} samples/s")
    if args.no_realtime:
        os.environ["ARMLAB_BENCH_REALTIME"] = "0"
    result.update(server_loop_cost(args.loop_seconds, rounds=args.loop_rounds))
    result.update(loop_cost(args.paced_seconds, rounds=args.paced_rounds))
    result.update(downloads(base))
    result["goals"] = {"write_samples_per_s": 200_000, "loop_recording_cost_p99": 0.05, "download_s": 3.0,
                       "download_peak_mb": "independent of length (compare download_peak_mb_1min)"}
    result["samples"] = {"write": TEN_MINUTES, "channels_write": 16, "download_10min": TEN_MINUTES,
                         "channels_download": int(base.shape[1])}
    result["load_average_end"] = [round(x, 2) for x in os.getloadavg()]   # a shared machine: context for the numbers
    print(json.dumps(result))


if __name__ == "__main__":
    main()
