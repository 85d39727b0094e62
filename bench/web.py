"""The web process under load: event-loop lag, /api/health latency and E-stop → zero torque.

The lab server runs as its own process (``armlab serve`` on loopback, the sim
driver, SQLite in a temporary folder, sessions recorded); the load runs in a
second process (50 telemetry WebSocket viewers on whichever experiment runs,
40 reading every message and 10 that connect and never read a byte) and in
threads here (an import of a 6 s measurement CSV over and over, an analysis
job on the imported session over and over). Meanwhile this process:

* starts an experiment (flexarm-default, PD, recorded), lets it run
  ``--run-s`` with the viewers attached, fires the E-stop at the dedicated
  endpoint (``estop_endpoint`` of ``GET /api/status``), and measures from
  just before the request is sent to the start of the loop cycle that wrote
  zero torque (``t0_monotonic`` of the telemetry hello + ``t`` of the
  session's ``stopped`` event; both CLOCK_MONOTONIC, one machine) — the
  recorded torque of that cycle is checked to be zero; then resets the latch
  and starts the next one, ``--estops`` times;
* asks ``GET /api/health`` every 20 ms from a thread of its own (keep-alive);
* at the end reads ``web.loop_lag_p99_ms`` / ``web.loop_lag_max_ms`` from
  ``GET /api/status?lag_window_s=…``, the server's own probe over the
  measured phase (the warm-up, the first analysis compiling its kernels, is left out).

Prints one JSON object: ``loop_lag_p99_ms``, ``loop_lag_max_ms``,
``health_p99_ms``, ``estop_p50_ms``, ``estop_p99_ms``, ``estop_max_ms`` (goals:
≤ 20, ≤ 100, ≤ 50, p99 ≤ 5) and how the run went (viewers connected, imports
and analyses completed, messages read, the E-stop reply times).

Loopback only; bounded by ``--max-seconds`` (default 240).
Usage: ``python bench/web.py [--estops 20] [--run-s 1.5]``.
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import multiprocessing as mp
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OPERATOR, VIEWER = "bench-operator-token", "bench-viewer-token"
READERS, SILENT = 40, 10


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Http:
    """A keep-alive HTTP/1.1 client on loopback (one per thread)."""

    def __init__(self, port: int, token: str = OPERATOR):
        self.port, self.token = port, token
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)

    def call(self, method: str, path: str, body: dict | None = None, raw: bytes | None = None,
             headers: dict | None = None) -> tuple[int, object]:
        h = {"Authorization": f"Bearer {self.token}", **(headers or {})}
        data = raw
        if body is not None:
            data = json.dumps(body).encode()
            h["Content-Type"] = "application/json"
        for attempt in (0, 1):
            try:
                self.conn.request(method, path, body=data, headers=h)
                r = self.conn.getresponse()
                text = r.read()
                break
            except (http.client.HTTPException, OSError):
                self.conn.close()
                self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
                if attempt:
                    raise
        try:
            return r.status, json.loads(text) if text else None
        except ValueError:
            return r.status, text


# --------------------------------------------------------------------------- viewers (own process)
def viewers_main(port: int, stop: mp.Event, connected: mp.Value, messages: mp.Value) -> None:
    """Keep READERS reading and SILENT never-reading WebSockets on the running experiment."""
    import websockets

    async def silent(eid: str, done: asyncio.Event) -> None:
        # a raw socket: the upgrade request, then never a recv (the server's send buffer fills)
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", port))
        s.sendall((f"GET /ws/telemetry?experiment={eid}&token={VIEWER} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                   "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                   "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        with connected.get_lock():
            connected.value += 1
        await done.wait()
        s.close()

    async def reader(eid: str, done: asyncio.Event) -> None:
        try:
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws/telemetry?experiment={eid}&token={VIEWER}",
                                          max_size=None) as ws:
                with connected.get_lock():
                    connected.value += 1
                n = 0
                async for msg in ws:
                    n += 1
                    if '"type":"end"' in msg or '"type": "end"' in msg:
                        break
                with messages.get_lock():
                    messages.value += n
        except Exception:
            pass
        done.set()

    async def main() -> None:
        api = Http(port, VIEWER)
        seen: set[str] = set()
        while not stop.is_set():
            st, exps = await asyncio.to_thread(api.call, "GET", "/api/experiments")
            run = [e for e in (exps or []) if e["state"] == "running" and e["id"] not in seen]
            if not run:
                await asyncio.sleep(0.05)
                continue
            eid = run[0]["id"]
            seen.add(eid)
            done = asyncio.Event()
            tasks = [asyncio.create_task(reader(eid, done)) for _ in range(READERS)]
            tasks += [asyncio.create_task(silent(eid, done)) for _ in range(SILENT)]
            await done.wait()
            await asyncio.gather(*tasks, return_exceptions=True)
            with connected.get_lock():
                connected.value = 0

    asyncio.run(main())


# --------------------------------------------------------------------------- background load (threads)
def import_loop(port: int, stop: threading.Event, out: dict) -> None:
    from plant.excitation import excitation
    from plant.rig import load_rig
    from plant.simulate import simulate

    rig = load_rig("flexarm-default")
    csv = simulate(rig, excitation(rig, "pulses", 6.0), 6.0, ["modal_damping:ratio=0.015"], seed=5).to_csv_text()
    boundary = "benchboundary7"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"rig_name\"\r\n\r\nflexarm-default\r\n"
            f"--{boundary}\r\nContent-Disposition: form-data; name=\"measurement\"; filename=\"m.csv\"\r\n"
            f"Content-Type: text/csv\r\n\r\n{csv}\r\n--{boundary}--\r\n").encode()
    api = Http(port)
    while not stop.is_set():
        st, r = api.call("POST", "/api/sessions/import", raw=body,
                         headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        if st == 201:
            out["imports"] += 1
            out["imported"] = r["id"]
        else:
            out["import_errors"].append(f"{st}: {str(r)[:200]}")
            time.sleep(0.5)


def analysis_loop(port: int, stop: threading.Event, out: dict) -> None:
    api = Http(port)
    while not stop.is_set() and out.get("imported") is None:
        time.sleep(0.1)
    while not stop.is_set():
        st, job = api.call("POST", f"/api/sessions/{out['imported']}/analysis")
        if st != 202:
            out["analysis_errors"].append(f"{st}: {str(job)[:200]}")
            time.sleep(0.5)
            continue
        while not stop.is_set():
            st, j = api.call("GET", f"/api/analysis/{job['id']}")
            if j["state"] in ("done", "failed"):
                out["analyses"] += j["state"] == "done"
                break
            time.sleep(0.2)


def health_loop(port: int, stop: threading.Event, lat: list) -> None:
    api = Http(port)
    while not stop.is_set():
        t0 = time.perf_counter()
        st, _ = api.call("GET", "/api/health")
        lat.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.02)


# --------------------------------------------------------------------------- E-stop trials
def hello_t0(port: int, eid: str) -> float | None:
    """t0_monotonic of the experiment's loop (the telemetry hello)."""
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{port}/ws/telemetry?experiment={eid}&token={VIEWER}",
                     open_timeout=120) as ws:
        return json.loads(ws.recv(timeout=30))["t0_monotonic"]


def estop_trial(api: Http, port: int, estop_port: int, run_s: float, connected, deadline: float) -> dict:
    st, exp = api.call("POST", "/api/experiments", {"rig": "flexarm-default", "driver": "sim", "controller": "pd"})
    if st != 201:
        raise RuntimeError(f"start failed: {st} {exp}")
    eid, sid = exp["id"], exp["session_id"]
    t0 = None
    while t0 is None and time.monotonic() < deadline:
        t0 = hello_t0(port, eid)
    end = time.monotonic() + run_s
    while time.monotonic() < end or connected.value < READERS + SILENT:
        if time.monotonic() > deadline:
            break
        time.sleep(0.02)
    viewers = connected.value
    es = http.client.HTTPConnection("127.0.0.1", estop_port, timeout=30)
    es.connect()
    sent = time.monotonic()
    es.request("POST", "/estop", headers={"Authorization": f"Bearer {OPERATOR}", "Content-Length": "0"})
    r = es.getresponse()
    reply = json.loads(r.read())
    replied = time.monotonic()
    es.close()
    if r.status != 200 or eid not in reply["flagged"]:
        raise RuntimeError(f"E-stop refused: {r.status} {reply}")
    info = None
    while time.monotonic() < deadline + 60:
        st, info = api.call("GET", f"/api/sessions/{sid}")
        if st == 200 and info["end_reason"] is not None:
            break
        time.sleep(0.05)
    stop_ev = [e for e in info["events"] if e["kind"] == "stopped"][-1]
    st, tail = api.call("GET", f"/api/sessions/{sid}/samples?channels=cycle,torque&t0={stop_ev['t'] - 0.005}"
                        f"&max_points=20000")
    tau = tail["columns"]["torque"]
    api.call("POST", "/api/estop/reset")
    return {"ms": (t0 + stop_ev["t"] - sent) * 1e3, "reply_ms": (replied - sent) * 1e3,
            "zero_torque": tau[-1] == 0.0, "end_reason": info["end_reason"], "viewers": viewers,
            "samples_lost": info.get("samples_lost", 0)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estops", type=int, default=20, help="E-stop trials (each a new experiment)")
    ap.add_argument("--run-s", type=float, default=1.5, help="s each experiment runs with the viewers before its E-stop")
    ap.add_argument("--max-seconds", type=float, default=240.0, help="bound on the whole benchmark")
    args = ap.parse_args()
    t_start = time.monotonic()
    deadline = t_start + args.max_seconds

    tmp = Path(tempfile.mkdtemp(prefix="armlab-bench-web-"))
    port, viser_port = free_port(), free_port()
    env = {**os.environ, "ARMLAB_OPERATOR_TOKEN": OPERATOR, "ARMLAB_VIEWER_TOKEN": VIEWER,
           "ARMLAB_DATA_DIR": str(tmp), "ARMLAB_VISER_PORT": str(viser_port), "ARMLAB_ESTOP_PORT": "0",
           "ARMLAB_LAG_WINDOW_S": str(int(args.max_seconds)), "PYTHONPATH": str(ROOT),
           "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))}
    env.pop("ARMLAB_DATABASE_URL", None)
    log = open(tmp / "server.log", "w")
    server = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port), "--log-level", "warning"],
                              cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    stop_mp, stop = mp.Event(), threading.Event()
    viewers = None
    threads: list[threading.Thread] = []
    load = {"imports": 0, "imported": None, "import_errors": [], "analyses": 0, "analysis_errors": []}
    health: list[float] = []
    trials: list[dict] = []
    errors: list[str] = []
    web: dict = {"loop_lag_p99_ms": None, "loop_lag_max_ms": None}
    measured_from = time.monotonic()
    messages = None
    try:
        api = Http(port)
        while True:
            try:
                if api.call("GET", "/api/health")[0] == 200:
                    break
            except OSError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server did not come up: {(tmp / 'server.log').read_text()[-2000:]}")
            time.sleep(0.2)
        status = api.call("GET", "/api/status")[1]
        estop_port = status["estop_endpoint"]["port"]

        ctx = mp.get_context("spawn")
        connected, messages = ctx.Value("i", 0), ctx.Value("l", 0)
        stop_mp = ctx.Event()
        viewers = ctx.Process(target=viewers_main, args=(port, stop_mp, connected, messages), daemon=True)
        viewers.start()
        for fn, a in ((import_loop, (port, stop, load)), (analysis_loop, (port, stop, load)),
                      (health_loop, (port, stop, health))):
            threads.append(threading.Thread(target=fn, args=a, daemon=True))
            threads[-1].start()
        while load["analyses"] == 0 and not load["analysis_errors"] and time.monotonic() < deadline - 60:
            time.sleep(0.2)   # the first analysis compiles what it needs: part of the warm-up
        health.clear()
        measured_from = time.monotonic()
        for _ in range(args.estops):
            if time.monotonic() > deadline - 30:
                errors.append(f"stopped after {len(trials)} E-stops: --max-seconds reached")
                break
            try:
                trials.append(estop_trial(api, port, estop_port, args.run_s, connected, deadline))
            except Exception as exc:
                errors.append(f"{type(exc).__name__}: {exc}")
                try:
                    api.call("POST", "/api/estop/reset")
                    for e in api.call("GET", "/api/experiments")[1] or []:
                        if e["state"] in ("starting", "running"):
                            api.call("POST", f"/api/experiments/{e['id']}/stop")
                except Exception as exc2:
                    errors.append(f"cleanup: {type(exc2).__name__}: {exc2}")
        status = api.call("GET", f"/api/status?lag_window_s={time.monotonic() - measured_from:.3f}")[1]
        web = status["web"]
    except Exception as exc:
        errors.append(f"aborted: {type(exc).__name__}: {exc}")
    finally:
        stop.set()
        stop_mp.set()
        for t in threads:
            t.join(30)
        if viewers is not None:
            viewers.join(10)
            if viewers.is_alive():
                viewers.terminate()
        server.terminate()
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)

    ms = np.array([t["ms"] for t in trials]) if trials else np.array([np.nan])
    hl = np.array(health) if health else np.array([np.nan])
    out = {
        "loop_lag_p99_ms": web["loop_lag_p99_ms"], "loop_lag_max_ms": web["loop_lag_max_ms"],
        "health_p99_ms": round(float(np.percentile(hl, 99)), 2),
        "estop_p50_ms": round(float(np.percentile(ms, 50)), 3), "estop_p99_ms": round(float(np.percentile(ms, 99)), 3),
        "estop_max_ms": round(float(ms.max()), 3),
        "goals": {"loop_lag_p99_ms": 20, "loop_lag_max_ms": 100, "health_p99_ms": 50, "estop_p99_ms": 5},
        "estops": len(trials), "estop_zero_torque_all": all(t["zero_torque"] for t in trials),
        "estop_reasons": sorted({t["end_reason"] for t in trials}),
        "estop_reply_p50_ms": round(float(np.percentile([t["reply_ms"] for t in trials], 50)), 2) if trials else None,
        "estop_reply_max_ms": round(float(max(t["reply_ms"] for t in trials)), 2) if trials else None,
        "viewers_min": min((t["viewers"] for t in trials), default=0), "viewers_goal": READERS + SILENT,
        "samples_lost": sum(t["samples_lost"] for t in trials),
        "health_p50_ms": round(float(np.percentile(hl, 50)), 2), "health_max_ms": round(float(hl.max()), 2),
        "health_requests": len(health), "loop_lag_rounds": web.get("loop_lag_rounds"),
        "loop_lag_window_s": web.get("loop_lag_window_s"),
        "imports": load["imports"], "analyses": load["analyses"], "messages_read": messages.value if messages is not None else 0,
        "measured_s": round(time.monotonic() - measured_from, 1), "total_s": round(time.monotonic() - t_start, 1),
        "errors": errors + load["import_errors"][:3] + load["analysis_errors"][:3],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
