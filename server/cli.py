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
            key = "__".join(str(p) for p in e["loc"])
            name = f"--{key}" if key in overrides else "ARMLAB_" + key.upper()
            print(f"armlab serve: error: {name} = {e.get('input')!r}: {e['msg']}", file=sys.stderr)
        return 2
    check_database_url(settings.database_url)   # InputError: one line from armlab.cli
    check_rig_files(settings)
    try:
        sock = listening_socket(settings)
    except (OSError, OverflowError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        print(f"armlab serve: error: cannot listen on {settings.host}:{settings.port}: {why}; choose another "
              "--port / ARMLAB_PORT (0: any free port) or --host / ARMLAB_HOST", file=sys.stderr)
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
    server = uvicorn.Server(config)
    startup = StartupFailure(server, debug=getattr(args, "debug", False))
    logging.getLogger("uvicorn.error").addFilter(startup)
    try:
        server.run(sockets=[sock])
    except SystemExit:
        if server.started:
            raise
    if not server.started:   # the lifespan failed (uvicorn logged it and exits with 3)
        hint = "" if startup.debug else " (run with --debug for the traceback)"
        print(f"armlab serve: error: the server did not start: {startup.reason or 'see the log above'}; check "
              f"ARMLAB_DATABASE_URL, ARMLAB_DATA_DIR and ARMLAB_RIG_FILES{hint}", file=sys.stderr)
        return 1
    return 0


class StartupFailure:
    """Filter on ``uvicorn.error`` until the server has started: a failed start-up's traceback
    becomes ``reason`` (its last line) for one error line, and is printed only with ``--debug``."""

    def __init__(self, server, debug: bool):
        self.server, self.debug, self.reason = server, debug, None

    def filter(self, record) -> bool:
        if self.server.started:
            return True
        import traceback

        text = record.getMessage()
        if record.exc_info:
            text += "\n" + "".join(traceback.format_exception(*record.exc_info))
        if "Traceback (most recent call last)" in text:
            lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith((" ", "\t"))]
            lines = [ln for ln in lines if not ln.startswith(("(Background on this error", "The above exception",
                                                             "During handling", "Traceback"))]
            self.reason = lines[-1] if lines else None
            return self.debug
        if text.startswith(("Application startup failed", "Exception in 'lifespan'")):
            return self.debug
        return True


def check_database_url(url: str | None, name: str = "ARMLAB_DATABASE_URL") -> None:
    """Refuse a database URL SQLAlchemy cannot parse or has no driver for, before anything starts.

    Only the URL and its driver are checked, not the connection: a database that is down at
    start-up is the store's to wait for (docs/sessions.md), not a start-up error.
    """
    if not url:
        return
    import sqlalchemy as sa

    from plant.errors import InputError

    try:
        u = sa.engine.make_url(url)
        u.get_dialect()   # imports the dialect and its DBAPI driver
    except (sa.exc.ArgumentError, sa.exc.NoSuchModuleError, ImportError) as exc:
        raise InputError(f"{name} = {redact_url(url)!r}: not a usable SQLAlchemy URL ({exc}); give e.g. "
                         "postgresql+psycopg://user@host:5432/armlab, or leave it unset for SQLite in the "
                         "data folder") from None


def redact_url(url: str) -> str:
    """``url`` with any password hidden (for messages)."""
    import sqlalchemy as sa

    try:
        return sa.engine.make_url(url).render_as_string(hide_password=True)
    except Exception:   # not parseable: nothing to hide that we could find; show it as given
        return url


def check_rig_files(settings) -> None:
    """Load ``ARMLAB_RIG_FILES`` once before serving, so a bad file is one line, not a failed start-up."""
    from plant.errors import RigError

    from server.app import load_rigs

    try:
        load_rigs(settings)
    except RigError as exc:
        raise RigError(exc.key, exc.value, f"{exc.rule} (in ARMLAB_RIG_FILES; fix the file or remove it "
                                           "from the list)", exc.source) from None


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
    # listening from here on: a client that connects while the app is still starting up waits in the
    # backlog instead of being refused (uvicorn only listens after "Application startup complete")
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock
