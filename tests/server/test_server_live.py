"""A real server (uvicorn on loopback) with real WebSocket clients: one slow client loses
frames, is told so by ``seq``, and slows neither the loop nor the other clients. Plus the
dashboard's static files, the start-up cookie and ``armlab serve`` itself."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from srvhelp import OP, OPERATOR, VI, VIEWER, controllers, make_settings, need


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    uvicorn = need("uvicorn", "uvicorn")
    from server.app import create_app

    front = tmp_path_factory.mktemp("frontend")
    (front / "index.html").write_text("<!doctype html><title>armlab</title>")
    from server.cli import listening_socket

    settings = make_settings(tmp_path_factory.mktemp("data"), frontend_dir=front, port=free_port(),
                             stream={"queue_messages": 4})
    port = settings.port
    app = create_app(settings, controllers=controllers())
    srv = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws="websockets-sansio"))
    th = threading.Thread(target=srv.run, kwargs={"sockets": [listening_socket(settings)]}, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    yield f"127.0.0.1:{port}"
    srv.should_exit = True
    th.join(20)


class RawClient:
    """A WebSocket client on a bare socket with a tiny receive buffer: it reads only when told,
    so while it does not, TCP pushes back on the server (a client on a slow link)."""

    def __init__(self, host: str, port: int, path: str):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect((host, port))
        self.sock.sendall((f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                           "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                           "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self.sock.recv(4096)
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head

    def _need(self, n: int) -> None:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "connection closed"
            self.buf += chunk

    def recv(self) -> str:
        """One text message (server frames are unmasked; no fragmentation from this server)."""
        self._need(2)
        n, off = self.buf[1] & 0x7F, 2
        if n == 126:
            self._need(4)
            n, off = int.from_bytes(self.buf[2:4], "big"), 4
        elif n == 127:
            self._need(10)
            n, off = int.from_bytes(self.buf[2:10], "big"), 10
        self._need(off + n)
        payload, self.buf = self.buf[off:off + n], self.buf[off + n:]
        return payload.decode()

    def close(self) -> None:
        self.sock.close()


def test_slow_client_loses_frames_not_the_loop(server):
    httpx = need("httpx", "httpx")
    need("websockets", "websockets")
    from websockets.sync.client import connect

    base = f"http://{server}"
    r = httpx.post(f"{base}/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "pd"},
                   headers=OP, timeout=30)
    assert r.status_code == 201, r.text
    eid = r.json()["id"]
    url = f"ws://{server}/ws/telemetry?experiment={eid}&token={VIEWER}"

    slow = RawClient("127.0.0.1", int(server.split(":")[1]), f"/ws/telemetry?experiment={eid}&token={VIEWER}")
    fast_seqs: list[list[int]] = [[], []]
    stop = threading.Event()

    def fast(i):
        with connect(url, max_size=None) as ws:
            while not stop.is_set():
                m = json.loads(ws.recv(timeout=5))
                if m["type"] == "telemetry":
                    fast_seqs[i].append(m["seq"])

    threads = [threading.Thread(target=fast, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    status = lambda: next(e for e in httpx.get(f"{base}/api/status", headers=VI).json()["experiments"]  # noqa: E731
                          if e["id"] == eid)["loop"]
    assert json.loads(slow.recv())["type"] == "hello"
    loop0 = status()
    c0, t0 = loop0["cycles"], time.monotonic()
    time.sleep(3.0)                               # the slow client reads nothing meanwhile
    c1, t1 = status()["cycles"], time.monotonic()
    seqs = []
    while len(seqs) < 400 and not (len(seqs) > 2 and seqs[-1] - seqs[-2] > 1):   # what was buffered, then the gap
        m = json.loads(slow.recv())
        if m["type"] == "telemetry":
            seqs.append(m["seq"])
    stop.set()
    for t in threads:
        t.join(10)
    slow.close()
    httpx.post(f"{base}/api/experiments/{eid}/stop", headers=OP, timeout=30)

    gaps = [b - a for a, b in zip(seqs, seqs[1:]) if b - a != 1]
    assert gaps and all(g > 1 for g in gaps), f"the slow client is told it lost frames: {seqs}"
    for s in fast_seqs:
        assert len(s) > 100 and s == list(range(s[0], s[0] + len(s))), "fast clients lose nothing"
    # a real-time loop keeps its rate over the stall; one refused real-time scheduling (it says so) may be slowed
    # by a loaded machine, but a loop held up by the slow client would have made next to no cycles
    rate = (c1 - c0) / (t1 - t0)
    if loop0["realtime"]:
        assert rate > 900, f"the loop kept its rate (average over the stall): {rate:.0f} Hz"
    else:
        assert rate > 300 and "not real-time" in loop0["warning"], f"the loop was not held up: {rate:.0f} Hz"


def test_dashboard_files_and_start_up_cookie(server):
    httpx = need("httpx", "httpx")
    r = httpx.get(f"http://{server}/?token={OPERATOR}")
    assert r.status_code == 200 and "armlab" in r.text
    assert r.cookies.get("armlab_token") == OPERATOR
    assert "samesite=strict" in r.headers["set-cookie"].lower()
    r = httpx.get(f"http://{server}/?token=wrong")
    assert r.status_code == 200 and "armlab_token" not in r.cookies
    assert httpx.get(f"http://{server}/api/health").json()["status"] == "ok"


def test_armlab_serve_prints_the_url_and_serves(tmp_path):
    httpx = need("httpx", "httpx")
    port = free_port()
    env = {**os.environ, "ARMLAB_DATA_DIR": str(tmp_path), "ARMLAB_RECORD_SESSIONS": "false"}
    env.pop("ARMLAB_OPERATOR_TOKEN", None)
    p = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port), "--log-level", "warning"],
                         env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        lines = [p.stderr.readline() for _ in range(3)]
        url = next(ln for ln in lines if "operator" in ln).split()[-1]
        assert url.startswith(f"http://127.0.0.1:{port}/?token=")
        token = url.split("token=")[1]
        deadline = time.monotonic() + 30
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/status", headers={"Authorization": f"Bearer {token}"})
                break
            except httpx.ConnectError:
                assert time.monotonic() < deadline, "server did not come up"
                time.sleep(0.1)
        assert r.status_code == 200 and r.json()["experiments"] == []
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(30) in (0, 130)   # 130: Ctrl-C, after a graceful shutdown
