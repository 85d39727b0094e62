"""The E-stop: ``POST /api/estop`` and ``POST /api/estop/reset`` (operator), and a dedicated endpoint.

The E-stop stops every running experiment (reason ``estop``: zero torque at
the next cycle) and latches: no experiment starts and no setpoint or gains
change is accepted until it is reset.

The stop itself does not wait for the event loop: it is a flag in each
experiment's shared-memory ring that the loop reads every cycle
(:meth:`server.experiments.ExperimentManager.estop_now`). Two ways in:

* :class:`EstopServer`, a small ``ThreadingHTTPServer`` on its own port
  (``settings.estop_port``, ``ARMLAB_ESTOP_PORT``; 0 = any free port,
  announced in ``GET /api/status`` as ``estop_endpoint``). ``POST /estop``
  with the operator's ``Authorization: Bearer`` token sets the flags from the
  server's own thread, answers, and only then tells the event loop
  (``call_soon_threadsafe``) to latch. It answers a stalled event loop just
  the same. CORS: the dashboard (any host on the web server's port, or one of
  ``settings.estop_origins``) may call it from the page; the preflight is
  answered here too;
* ``POST /api/estop``, which sets the flags synchronously before its first
  ``await`` (the dashboard's fallback).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import urlsplit

from fastapi import APIRouter

from server.auth import Operator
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
    owner: "EstopServer"


class EstopServer:
    """The dedicated E-stop endpoint (see the module docstring).

    Parameters
    ----------
    manager : the experiment manager (``estop_now`` from this server's threads)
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
        self._httpd = _Server((host, port), _Handler)
        self._httpd.owner = self
        self.host, self.port = self._httpd.server_address[:2]
        self.requests: dict[str, int] = {}      # by method, answered so far (preflights among them)
        self._count_lock = threading.Lock()
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.5},
                                        name="estop-endpoint", daemon=True)

    def start(self) -> "EstopServer":
        self._thread.start()
        return self

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(5.0)

    def info(self) -> dict[str, Any]:
        return {"port": self.port, "path": ESTOP_PATH, "method": "POST", "requests": dict(self.requests)}

    def count(self, method: str) -> None:
        with self._count_lock:
            self.requests[method] = self.requests.get(method, 0) + 1

    def origin_allowed(self, origin: str) -> bool:
        origin = origin.rstrip("/")
        if origin in self.origins:
            return True
        try:
            u = urlsplit(origin)
            port = u.port or {"http": 80, "https": 443}.get(u.scheme)
        except ValueError:
            return False
        return u.scheme in ("http", "https") and self.web_port is not None and port == self.web_port

    def trigger(self, by: str) -> dict[str, Any]:
        """Flag every ring now (this thread), then have the event loop latch and follow up."""
        out = self.manager.estop_now(by)
        try:
            self.loop.call_soon_threadsafe(self._latch, by)
        except RuntimeError:   # the event loop is closed: the server is shutting down, the flags are set
            pass
        return {"estop": "flagged", **out}

    def _latch(self, by: str) -> None:
        self.manager._spawn(self.manager.trigger_estop(by))
