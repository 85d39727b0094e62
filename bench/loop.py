"""Loop timing under load: 1 kHz for 60 s with 10 WebSocket clients (one slow) and a
session recording, beside the same loop with no clients. Prints one JSON object.

The server runs as its own process (this script with ``--serve``: the real app,
uvicorn on loopback, the sim driver on the flexible arm); the clients run here.
Every tick of each run is kept by a small tick consumer in the server and saved
at the end, so the period statistics cover every cycle, not a window.

Keys (issue 5): ``p50_us``, ``p99_us``, ``p999_us``, ``max_us`` — |actual period −
nominal period| over every cycle of the loaded run; ``overruns`` — cycles whose
work ended after the next deadline (loaded run); ``latency_p50_ms``,
``latency_p95_ms`` — from the start of the cycle that produced a sample to its
arrival at a (fast) client, every sample of every fast client; ``baseline_p99_us``
— the p99 period error with no clients and no recording; ``recording_p99_us`` —
with the recording and no clients; ``clients_cost_p99`` — loaded over
recording-only, − 1 (what the clients cost), ``clients_and_recording_cost_p99``
— loaded over the baseline, − 1. Extra keys say how the run went (scheduler,
cycles, late > 1 ms, the slow client's lost messages).

Usage: ``python bench/loop.py [--seconds 60]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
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


# --------------------------------------------------------------------------- server role
def serve(port: int, data_dir: str, ticks_dir: str, record: bool) -> None:
    import uvicorn

    sys.path.insert(0, str(ROOT))
    from server.app import create_app
    from server.cli import listening_socket
    from server.settings import Settings

    settings = Settings(host="127.0.0.1", port=port, data_dir=Path(data_dir), operator_token=OPERATOR,
                        viewer_token=VIEWER, record_sessions=record)
    app = create_app(settings)

    class KeepTicks:
        """Tick consumer: keeps every row and saves them when the experiment ends."""

        def __init__(self, exp):
            self.exp, self.parts = exp, []

        def on_rows(self, rows, first_seq, dropped):
            self.parts.append(rows)

        def on_event(self, *a):
            pass

        def on_end(self, reason, detail):
            np.save(Path(ticks_dir) / f"{self.exp.id}.npy", np.concatenate(self.parts))

    config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio")
    server = uvicorn.Server(config)

    async def main() -> None:
        task = asyncio.create_task(server.serve(sockets=[listening_socket(settings)]))
        while not server.started:
            await asyncio.sleep(0.05)
        app.state.manager.consumer_factories.append(KeepTicks)
        await task

    asyncio.run(main())


# --------------------------------------------------------------------------- client role
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SlowClient(threading.Thread):
    """Reads 4 messages a second (of 50) through a 4 KiB receive buffer (a client on a bad link)."""

    def __init__(self, port: int, path: str, stop: threading.Event):
        super().__init__(daemon=True)
        self.port, self.path, self.stop, self.seqs = port, path, stop, []

    def run(self) -> None:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", self.port))
        s.sendall((f"GET {self.path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                   "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        buf = b""
        while b"\r\n\r\n" not in buf:
            buf += s.recv(4096)
        buf = buf.split(b"\r\n\r\n", 1)[1]
        s.settimeout(5)
        while not self.stop.is_set():
            time.sleep(0.25)
            while True:                      # one text message; answer pings on the way
                while len(buf) < 10:
                    buf += s.recv(65536)
                op, n, off = buf[0] & 0x0F, buf[1] & 0x7F, 2
                if n == 126:
                    n, off = int.from_bytes(buf[2:4], "big"), 4
                elif n == 127:
                    n, off = int.from_bytes(buf[2:10], "big"), 10
                while len(buf) < off + n:
                    buf += s.recv(65536)
                payload, buf = buf[off:off + n], buf[off + n:]
                if op == 0x9:                # ping → pong (client frames are masked)
                    key = os.urandom(4)
                    s.sendall(bytes([0x8A, 0x80 | len(payload)]) + key
                              + bytes(b ^ key[i % 4] for i, b in enumerate(payload)))
                elif op == 0x1:
                    break
            msg = json.loads(payload)
            if msg.get("type") == "telemetry":
                self.seqs.append(msg["seq"])
        s.close()


async def fast_client(url: str, stop: asyncio.Event, latencies: list) -> None:
    from websockets.asyncio.client import connect

    async with connect(url, max_size=None) as ws:
        t0 = json.loads(await ws.recv())["t0_monotonic"]   # CLOCK_MONOTONIC of cycle 0, shared by all processes
        if t0 is None:
            raise RuntimeError("hello without t0_monotonic: connected before the loop's first cycle")
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 1.0)
            except asyncio.TimeoutError:
                continue
            now = time.monotonic()
            msg = json.loads(raw)
            if msg["type"] == "telemetry":
                latencies.append(now - (t0 + np.asarray(msg["samples"]["t"])))


def run_phase(base: str, port: int, seconds: float, clients: int, ticks_dir: Path, keep_errors: bool = False) -> dict:
    import httpx

    op = {"Authorization": f"Bearer {OPERATOR}"}
    body = {"rig": "flexarm-default", "driver": "sim", "controller": "lqr", "driver_options": {"seed": 0}}
    r = httpx.post(f"{base}/api/experiments", json=body, headers=op, timeout=60)
    r.raise_for_status()
    eid = r.json()["id"]
    latencies: list = []
    stop_t = threading.Event()
    slow = None

    async def clients_main() -> None:
        stop = asyncio.Event()
        url = f"ws://127.0.0.1:{port}/ws/telemetry?experiment={eid}&token={VIEWER}"
        tasks = [asyncio.create_task(fast_client(url, stop, latencies)) for _ in range(clients - 1)]
        await asyncio.sleep(seconds)
        stop.set()
        await asyncio.gather(*tasks)

    if clients:
        slow = SlowClient(port, f"/ws/telemetry?experiment={eid}&token={VIEWER}", stop_t)
        slow.start()
        asyncio.run(clients_main())
        stop_t.set()
    else:
        time.sleep(seconds)
    status = httpx.get(f"{base}/api/status", headers=op).json()
    loop = next(e for e in status["experiments"] if e["id"] == eid)["loop"]
    httpx.post(f"{base}/api/experiments/{eid}/stop", headers=op, timeout=60).raise_for_status()
    path = ticks_dir / f"{eid}.npy"
    deadline = time.monotonic() + 30
    while not path.exists():
        if time.monotonic() > deadline:
            raise RuntimeError("the server did not save the ticks")
        time.sleep(0.1)
    time.sleep(0.2)
    ticks = np.load(path)
    err_us = np.abs(ticks[1:, 2] - 1e-3) * 1e6
    out = {"cycles": int(len(ticks)), "overruns": int(loop["overruns"]), "scheduler": loop["scheduler"],
           "late_over_1ms": int((ticks[:, 3] > 1e-3).sum()),
           "p50_us": float(np.percentile(err_us, 50)), "p99_us": float(np.percentile(err_us, 99)),
           "p999_us": float(np.percentile(err_us, 99.9)), "max_us": float(err_us.max())}
    if keep_errors:
        out["errors_us"] = err_us
    if latencies:
        lat = np.concatenate(latencies) * 1e3
        out.update(latency_p50_ms=float(np.percentile(lat, 50)), latency_p95_ms=float(np.percentile(lat, 95)),
                   samples_received=int(lat.size))
    if slow is not None:
        s = slow.seqs
        out["slow_client_messages"] = len(s)
        out["slow_client_lost_messages"] = int(sum(b - a - 1 for a, b in zip(s, s[1:]) if b - a > 1))
    return out


def with_server(tmp: Path, record: bool, phase):
    """Start a bench server (recording sessions or not), run ``phase(base, port, ticks_dir)``, stop it."""
    import httpx

    ticks_dir = tmp / "ticks"
    ticks_dir.mkdir(parents=True)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))}
    cmd = [sys.executable, __file__, "--serve", "--port", str(port), "--data-dir", str(tmp / "data"),
           "--ticks-dir", str(ticks_dir)] + (["--record"] if record else [])
    srv = subprocess.Popen(cmd, env=env)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                httpx.get(f"{base}/api/health").raise_for_status()
                break
            except httpx.HTTPError:
                if time.monotonic() > deadline or srv.poll() is not None:
                    raise RuntimeError("bench server did not start")
                time.sleep(0.2)
        time.sleep(3.0)   # the warm loop process finishes importing
        return phase(base, port, ticks_dir)
    finally:
        srv.terminate()
        srv.wait(30)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--data-dir", help=argparse.SUPPRESS)
    ap.add_argument("--ticks-dir", help=argparse.SUPPRESS)
    ap.add_argument("--record", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.port, args.data_dir, args.ticks_dir, args.record)
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="armlab-bench-loop-"))
    try:
        baseline = with_server(tmp / "baseline", False,
                               lambda base, port, td: run_phase(base, port, args.seconds, 0, td))
        recording = with_server(tmp / "recording", True,
                                lambda base, port, td: run_phase(base, port, args.seconds, 0, td))
        loaded = with_server(tmp / "loaded", True,
                             lambda base, port, td: run_phase(base, port, args.seconds, args.clients, td))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {k: loaded[k] for k in ("p50_us", "p99_us", "p999_us", "max_us", "overruns")}
    out.update(latency_p50_ms=loaded.get("latency_p50_ms"), latency_p95_ms=loaded.get("latency_p95_ms"),
               baseline_p99_us=baseline["p99_us"])
    out.update(seconds=args.seconds, clients=args.clients, scheduler=loaded["scheduler"], cycles=loaded["cycles"],
               late_over_1ms_fraction=loaded["late_over_1ms"] / loaded["cycles"],
               # the same loop, recording, without the clients: what the clients alone cost
               recording_p99_us=recording["p99_us"],
               clients_cost_p99=loaded["p99_us"] / recording["p99_us"] - 1.0 if recording["p99_us"] else None,
               clients_and_recording_cost_p99=loaded["p99_us"] / baseline["p99_us"] - 1.0 if baseline["p99_us"] else None,
               baseline_p50_us=baseline["p50_us"], baseline_p999_us=baseline["p999_us"],
               baseline_max_us=baseline["max_us"], baseline_overruns=baseline["overruns"],
               samples_received=loaded.get("samples_received"),
               slow_client_messages=loaded.get("slow_client_messages"),
               slow_client_lost_messages=loaded.get("slow_client_lost_messages"))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
