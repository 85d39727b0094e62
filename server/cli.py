"""``armlab serve``: the lab server (uvicorn) with the dashboard, REST and telemetry."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="start the lab server (dashboard, REST API, telemetry)",
                       description="Start the lab server. Settings come from ARMLAB_* environment variables "
                                   "(docs/server.md); --host and --port override ARMLAB_HOST and ARMLAB_PORT.")
    p.add_argument("--host", help="bind address (default 127.0.0.1: loopback only)")
    p.add_argument("--port", type=int, help="port (default 8000)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    import ipaddress
    import logging

    import uvicorn
    from pydantic import ValidationError

    from server.app import create_app
    from server.settings import Settings, with_tokens

    overrides = {k: getattr(args, k) for k in ("host", "port") if getattr(args, k) is not None}
    try:
        settings, generated = with_tokens(Settings(**overrides))
    except ValidationError as exc:
        for e in exc.errors(include_url=False):
            name = "ARMLAB_" + "__".join(str(p) for p in e["loc"]).upper()
            print(f"armlab serve: error: {name} = {e.get('input')!r}: {e['msg']}", file=sys.stderr)
        return 2
    try:
        sock = listening_socket(settings)
    except OSError as exc:
        print(f"armlab serve: error: cannot listen on {settings.host}:{settings.port}: {exc.strerror}",
              file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    app = create_app(settings)
    shown = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    base = f"http://{shown}:{settings.port}"
    print("armlab lab server", file=sys.stderr)
    print(f"  operator (may move rigs):  {base}/?token={settings.operator_token}", file=sys.stderr)
    print(f"  viewer (read only):        {base}/?token={settings.viewer_token}", file=sys.stderr)
    print(f"  API documentation:         {base}/docs", file=sys.stderr)
    if generated:
        print("  (tokens generated for this run; set ARMLAB_OPERATOR_TOKEN / ARMLAB_VIEWER_TOKEN to fix them)",
              file=sys.stderr)
    try:
        loopback = ipaddress.ip_address(settings.host).is_loopback
    except ValueError:
        loopback = settings.host == "localhost"
    if not loopback:
        print(f"  WARNING: bound to {settings.host}: anyone who can reach this port and has a token can "
              "command the rigs; tokens travel in clear text without TLS", file=sys.stderr)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=args.log_level,
                            ws="websockets-sansio")
    from server.auth import install_redaction

    install_redaction()   # after uvicorn's logging set-up: no ?token= of an older client reaches the log
    uvicorn.Server(config).run(sockets=[sock])
    return 0


def listening_socket(settings):
    """The server's listening socket, with the per-connection send buffer bounded.

    Accepted connections inherit SO_SNDBUF, so a client that stops reading fills
    at most that much kernel buffer before its queue on the server overflows and
    it starts losing frames (seen in ``seq``), instead of lagging by seconds.
    """
    import socket

    family = socket.AF_INET6 if ":" in settings.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if settings.stream.send_buffer_kb is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, settings.stream.send_buffer_kb * 1024)
    sock.bind((settings.host, settings.port))
    sock.set_inheritable(True)
    return sock
