"""The E-stop: ``POST /api/estop`` and ``POST /api/estop/reset`` (operator), and a dedicated endpoint.

The E-stop stops every running experiment (reason ``estop``: zero torque at
the next cycle) and latches: no experiment starts and no setpoint or gains
change is accepted until it is reset.

The stop itself does not wait for the event loop: it is a flag in each
experiment's shared-memory ring that the loop reads every cycle
(:meth:`server.experiments.ExperimentManager.estop_now`). Two ways in:

* :class:`EstopServer`, a small ``ThreadingHTTPServer`` in a process of its
  own (spawned; SCHED_FIFO at priority 1 where allowed, below the loop's) on
  its own port (``settings.estop_port``, ``ARMLAB_ESTOP_PORT``; 0 = any free
  port, announced in ``GET /api/status`` as ``estop_endpoint``). In a thread
  of the web process it waited for the GIL behind whatever held it (issue 13:
  E-stop p99 64 ms under load); its own process shares no GIL. The manager
  announces each experiment's ring by its shared-memory name
  (``estop_hooks``); ``POST /estop`` with the operator's ``Authorization:
  Bearer`` token sets the flags of the live rings from that process, tells
  the web process (a pipe; a thread there has the event loop latch,
  ``call_soon_threadsafe``) and answers. It answers a stalled or busy web
  process just the same. CORS: the dashboard (any host on the web server's
  port, or one of ``settings.estop_origins``) may call it from the page; the
  preflight is answered there too;
* ``POST /api/estop``, which sets the flags synchronously before its first
  ``await`` (the dashboard's fallback).
"""

from __future__ import annotations

import asyncio
import json
import logging
import multiprocessing as mp
import os
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from multiprocessing.connection import Connection
from typing import Any
from urllib.parse import urlsplit

from fastapi import APIRouter

from server.auth import Operator, Tokens
from server.ring import I_STATE, STATES, TickRing
from server.routes.deps import Manager, responses

log = logging.getLogger(__name__)

router = APIRouter(tags=["estop"])

ESTOP_PATH = "/estop"


@router.post("/api/estop", responses=responses(401, 403, 503), summary="stop everything and latch")
async def estop(manager: Manager, who: Operator) -> dict[str, Any]:
    return await manager.trigger_estop(who.role)   # its first statement flags every ring


@router.post("/api/estop/reset", responses=responses(401, 403, 409), summary="release the latch (running nothing)")
def estop_reset(manager: Manager, _: Operator) -> dict[str, Any]:
    return manager.reset_estop()


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"     # keep-alive: the dashboard's next E-stop reuses the connection
    disable_nagle_algorithm = True    # headers and body go out at once, no delayed-ACK wait
    timeout = 60                      # an idle kept-alive connection ends its thread
    server: "_Server"

    def log_message(self, fmt: str, *args: Any) -> None:
        log.debug("estop endpoint: " + fmt, *args)

    def _reply(self, code: int, body: dict[str, Any], extra: dict[str, str] | None = None) -> None:
        data = json.dumps(body).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        origin = self.headers.get("Origin")
        if origin and self.server.owner.origin_allowed(origin):
            self.send_header("Access-Control-Allow-Origin", origin)
            self.send_header("Vary", "Origin")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(data)

    def _discard_body(self) -> None:
        n = int(self.headers.get("Content-Length") or 0)
        if 0 < n <= 65536:
            self.rfile.read(n)
        elif n > 65536:
            self.close_connection = True

    def parse_request(self) -> bool:
        ok = super().parse_request()
        if ok:   # counted before it is handled, so a reply's reader sees its own request counted
            self.server.owner.count(self.command)
        return ok

    def do_OPTIONS(self) -> None:   # CORS preflight (Authorization is not a simple header)
        origin = self.headers.get("Origin")
        if not origin or not self.server.owner.origin_allowed(origin):
            self._reply(403, {"detail": f"origin {origin!r} may not call the E-stop endpoint"})
            return
        self._reply(200, {}, {"Access-Control-Allow-Methods": "POST, GET, OPTIONS",
                                "Access-Control-Allow-Headers": "Authorization, Content-Type",
                                "Access-Control-Max-Age": "7200"})   # Chromium's cap

    def _role(self) -> str | None:
        auth = self.headers.get("Authorization") or ""
        scheme, _, token = auth.partition(" ")
        return self.server.owner.tokens.role(token.strip()) if scheme.lower() == "bearer" else None

    def do_GET(self) -> None:
        """What the endpoint is and whether this token may fire it. The dashboard calls it when it
        learns the endpoint: its preflight puts POST with Authorization in the browser's preflight
        cache (``Access-Control-Max-Age``), so the E-stop itself is a single request."""
        if urlsplit(self.path).path != ESTOP_PATH:
            self._reply(404, {"detail": f"no route {self.path!r}; the E-stop is POST {ESTOP_PATH}"})
            return
        role = self._role()
        if role is None:
            self._reply(401, {"detail": "missing or invalid token: send 'Authorization: Bearer <operator token>'"},
                        {"WWW-Authenticate": "Bearer"})
            return
        self._reply(200, {**self.server.owner.info(), "may_fire": role == "operator"})

    def do_POST(self) -> None:
        received = time.monotonic()
        self._discard_body()
        if urlsplit(self.path).path != ESTOP_PATH:
            self._reply(404, {"detail": f"no route {self.path!r}; the E-stop is POST {ESTOP_PATH}"})
            return
        role = self._role()
        if role is None:
            self._reply(401, {"detail": "missing or invalid token: send 'Authorization: Bearer <operator token>'"},
                        {"WWW-Authenticate": "Bearer"})
            return
        if role != "operator":
            self._reply(403, {"detail": "the E-stop needs the operator token; the viewer token only reads"})
            return
        out = self.server.owner.trigger(role)
        self._reply(200, {**out, "received_monotonic": received})


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    owner: "_Endpoint"


COUNTED = ("GET", "POST", "OPTIONS")
_STATE_ENDED = (STATES.index("stopped"), STATES.index("failed"))


class _Endpoint:
    """The endpoint inside its process: the listening socket's owner, the rings it may flag.

    ``rings``: experiment id → :class:`server.ring.TickRing`, attached from the names the web process
    sends (``("add", id, name)`` / ``("remove", id)``) on ``conn``; ``requested``: the shared byte the
    manager reads before it registers a new ring (:meth:`EstopServer.requested`)."""

    def __init__(self, conn: Connection, tokens: Tokens, web_port: int | None, origins: set[str],
                 counts: Any, requested: Any, port: int):
        self.conn, self.tokens, self.web_port, self.origins = conn, tokens, web_port, origins
        self.counts, self.requested, self.port = counts, requested, port
        self.rings: dict[str, TickRing] = {}
        self.lock = threading.Lock()     # the pipe and the rings: one thread at a time
        self.stopping = threading.Event()

    def origin_allowed(self, origin: str) -> bool:
        return origin_allowed(origin, self.origins, self.web_port)

    def count(self, method: str) -> None:
        if method in COUNTED:
            with self.counts.get_lock():
                self.counts[COUNTED.index(method)] += 1

    def info(self) -> dict[str, Any]:
        return endpoint_info(self.port, self.counts)

    def handle(self, msg: Any) -> None:
        """One message from the web process (the lock held)."""
        if msg is None:
            self.stopping.set()
        elif msg[0] == "add":
            try:
                self.rings[msg[1]] = TickRing.attach(msg[2])
            except (FileNotFoundError, ValueError):   # it ended before this process heard of it
                pass
        elif msg[0] == "remove":
            ring = self.rings.pop(msg[1], None)
            if ring is not None:
                ring.close()

    def trigger(self, by: str) -> dict[str, Any]:
        """Flag every live ring now (this process), then tell the web process to latch."""
        self.requested.value = 1     # first: the manager reads it after sending a new ring's name…
        flagged, seqs = [], {}
        with self.lock:
            while self.conn.poll(0):     # …so a ring it registered before reading it is in the pipe now
                self.handle(self.conn.recv())
            for eid, ring in self.rings.items():
                if int(ring.ints[I_STATE]) in _STATE_ENDED:
                    continue
                seqs[eid] = ring.request_estop()
                flagged.append(eid)
            try:
                self.conn.send(("estop", by))
            except OSError:   # the web process is gone: the flags are set, nobody is left to latch
                pass
        return {"estop": "flagged", "flagged": flagged, "seq": seqs, "by": by}


def origin_allowed(origin: str, origins: set[str], web_port: int | None) -> bool:
    """May a page from ``origin`` call the endpoint? (one of ``origins``, or any host on the web port)"""
    origin = origin.rstrip("/")
    if origin in origins:
        return True
    try:
        u = urlsplit(origin)
        port = u.port or {"http": 80, "https": 443}.get(u.scheme)
    except ValueError:
        return False
    return u.scheme in ("http", "https") and web_port is not None and port == web_port


def endpoint_info(port: int, counts: Any) -> dict[str, Any]:
    requests = {m: int(counts[i]) for i, m in enumerate(COUNTED) if counts[i]}
    return {"port": port, "path": ESTOP_PATH, "method": "POST", "requests": requests}


def _raise_priority() -> str:
    """SCHED_FIFO at the lowest real-time priority (above every ordinary process, below the loop's), if allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        return "SCHED_FIFO 1"
    except (AttributeError, OSError):   # not allowed here: an ordinary process of its own still has no GIL to share
        return "SCHED_OTHER"


def endpoint_main(conn: Connection, host: str, port: int, tokens: tuple[str, str], web_port: int | None,
                  origins: list[str], counts: Any, requested: Any) -> None:
    """The E-stop endpoint's process: listen, answer, flag; until the web process says stop or goes."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the server's; it closes the endpoint
    policy = _raise_priority()
    try:
        httpd = _Server((host, port), _Handler)
    except OSError as exc:
        conn.send(("error", f"cannot listen on {host}:{port}: {exc}"))
        return
    ep = _Endpoint(conn, Tokens(*tokens), web_port, {o.rstrip("/") for o in origins}, counts, requested,
                   httpd.server_address[1])
    httpd.owner = ep
    server = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.5}, daemon=True)
    server.start()
    conn.send(("port", ep.port, policy))
    try:
        while not ep.stopping.is_set():
            if not conn.poll(0.5):
                continue
            with ep.lock:
                while not ep.stopping.is_set() and conn.poll(0):
                    ep.handle(conn.recv())
    except (EOFError, OSError):   # the web process ended
        pass
    httpd.shutdown()
    httpd.server_close()
    for ring in ep.rings.values():
        ring.close()


class EstopServer:
    """The dedicated E-stop endpoint, in a process of its own (see the module docstring).

    Parameters
    ----------
    manager : the experiment manager (its rings are announced to the endpoint's process; the latch
        and the follow-up stop run on the event loop)
    tokens : :class:`server.auth.Tokens` (operator only)
    loop : the web process's event loop (the latch is queued on it)
    host, port : where to listen (port 0: any free port; :attr:`port` says which)
    web_port : the dashboard's port: pages from any host on it may call this endpoint
    origins : more allowed origins, e.g. ``["https://lab.example"]``
    """

    def __init__(self, manager: Any, tokens: Any, loop: asyncio.AbstractEventLoop, host: str = "127.0.0.1",
                 port: int = 0, web_port: int | None = None, origins: list[str] | tuple[str, ...] = ()):
        self.manager, self.tokens, self.loop = manager, tokens, loop
        self.web_port = web_port
        self.origins = {o.rstrip("/") for o in origins}
        self.host, self.port = host, port
        self.policy = None
        ctx = mp.get_context("spawn")
        self._counts = ctx.Array("q", len(COUNTED))
        self._requested = ctx.Value("b", 0)
        self._conn, child = ctx.Pipe()
        self._child = child
        self._proc = ctx.Process(target=endpoint_main, name="armlab-estop", daemon=True,
                                 args=(child, host, port, (tokens.operator, tokens.viewer), web_port,
                                       sorted(self.origins), self._counts, self._requested))
        self._send_lock = threading.Lock()
        self._reader: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        """The endpoint process's pid."""
        return self._proc.pid

    @property
    def requests(self) -> dict[str, int]:
        """Requests answered so far, by method (preflights among them)."""
        return endpoint_info(self.port, self._counts)["requests"]

    def start(self, timeout: float = 60.0) -> "EstopServer":
        """Start the process; return once it listens (:attr:`port`). Raises RuntimeError if it cannot."""
        self._proc.start()
        self._child.close()
        if not self._conn.poll(timeout):
            self._proc.kill()
            raise RuntimeError(f"the E-stop endpoint's process did not start within {timeout:g} s")
        msg = self._conn.recv()
        if msg[0] != "port":
            self._proc.join(5.0)
            raise RuntimeError(f"the E-stop endpoint: {msg[1]}")
        self.port, self.policy = msg[1], msg[2]
        self._reader = threading.Thread(target=self._read, name="estop-latch", daemon=True)
        self._reader.start()
        self.manager.estop_hooks = self
        return self

    def close(self) -> None:
        if getattr(self.manager, "estop_hooks", None) is self:
            self.manager.estop_hooks = None
        self._send(None)
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        if self._reader is not None:
            self._reader.join(5.0)
        self._conn.close()

    # ---- the manager's side (server.experiments.ExperimentManager.estop_hooks)
    def add_ring(self, exp_id: str, name: str) -> None:
        self._send(("add", exp_id, name))

    def remove_ring(self, exp_id: str) -> None:
        self._send(("remove", exp_id))

    def requested(self) -> bool:
        """Has the endpoint flagged since the last reset? (read by the manager before it registers a ring)"""
        return bool(self._requested.value)

    def reset(self) -> None:
        self._requested.value = 0

    def _send(self, msg: Any) -> None:
        with self._send_lock:
            try:
                self._conn.send(msg)
            except OSError:   # the endpoint's process is gone (closing)
                pass

    def _read(self) -> None:
        """Latch on the event loop for each E-stop the endpoint fired."""
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                return
            if msg[0] == "estop":
                self.trigger(msg[1])

    def info(self) -> dict[str, Any]:
        return {**endpoint_info(self.port, self._counts), "scheduler": self.policy, "alive": self._proc.is_alive()}

    def origin_allowed(self, origin: str) -> bool:
        return origin_allowed(origin, self.origins, self.web_port)

    def trigger(self, by: str) -> dict[str, Any]:
        """Flag every ring from the web process too (idempotent), then have the event loop latch and follow up."""
        out = self.manager.estop_now(by)
        try:
            self.loop.call_soon_threadsafe(self._latch, by)
        except RuntimeError:   # the event loop is closed: the server is shutting down, the flags are set
            pass
        return {"estop": "flagged", **out}

    def _latch(self, by: str) -> None:
        self.manager._spawn(self.manager.trigger_estop(by))
