"""The FastAPI application: :func:`create_app` builds it from one :class:`Settings`.

Lifespan, opened in this order and closed in the mirror order::

    event-loop lag probe (server.lag; /api/status reports it)
    session store (migrated; crashed recorders' spools stored, their sessions marked 'crashed'; an
        unreachable database is retried in the background and session routes answer 503 meanwhile)
    analysis jobs, imports, identifications (each a niced worker process, started on first use: server.workers)
    experiment manager (a warm loop process; per-experiment tick consumers)
    E-stop endpoint (its own process and port: server.routes.estop.EstopServer)
    3D view (viser on loopback, its publisher thread; a tick consumer per experiment)
    ── serving ──
    3D view: publisher and viser stopped
    E-stop endpoint: closed
    experiment manager: every running experiment stopped ('stopped'), loops joined
    the worker processes: stopped (a job still running fails, saying so)
    session store: recordings flushed and closed, store closed

Tests use ``with TestClient(create_app(settings)) as client:`` so the lifespan runs.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import math
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from armlab import __version__
from plant.errors import InputError
from server.auth import COOKIE, Tokens
from server.experiments import Conflict, DeviceError, ExperimentManager, NotFound
from server.settings import Settings, with_tokens

log = logging.getLogger(__name__)

REPO_FRONTEND = Path(__file__).resolve().parents[1] / "frontend"


def load_rigs(settings: Settings) -> dict[str, tuple[Any, str]]:
    """Built-in rigs plus ``settings.rig_files``: name → (rig, source)."""
    from plant.rig import builtin_rig_names, load_rig

    rigs = {n: (load_rig(n), "built-in") for n in builtin_rig_names()}
    for path in settings.rig_files:
        rig = load_rig(path)
        rigs[rig.name] = (rig, str(path))
    return rigs


def _input_error_detail(exc: InputError) -> list[dict[str, Any]]:
    from drivers.registry import OptionsError

    if isinstance(exc, OptionsError):
        return [{"loc": ["body", "driver_options", *e["loc"]], "msg": e["msg"], "type": e["type"],
                 "input": e.get("input")} for e in exc.errors]
    if isinstance(getattr(exc, "field", None), str):   # setpoint errors (server and trajectories)
        return [{"loc": ["body", exc.field], "msg": str(exc), "type": "input_error",
                 "input": getattr(exc, "value", None), "rule": getattr(exc, "rule", None)}]
    key = getattr(exc, "key", None)
    loc = ["body", key] if key else ["body"]
    return [{"loc": loc, "msg": str(exc), "type": "input_error", "input": getattr(exc, "value", None)}]


def _safe(o: Any) -> Any:
    """JSON-safe: non-finite floats become the strings 'NaN', 'Infinity', '-Infinity'."""
    if isinstance(o, float) and not math.isfinite(o):
        return "NaN" if o != o else ("Infinity" if o > 0 else "-Infinity")
    if isinstance(o, dict):
        return {str(k): _safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_safe(v) for v in o]
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    return str(o)


def sessions_available() -> bool:
    return all(importlib.util.find_spec(m) is not None for m in ("sessions.store", "sessions.recorder"))


def _controllers_module(controllers: Any) -> Any:
    if controllers is not None:
        return controllers
    return importlib.import_module("controllers")


def create_app(settings: Settings | None = None, *, controllers: Any = None, warm_loop: bool = True) -> FastAPI:
    """Build the app.

    Parameters
    ----------
    settings : the one settings object (default: read from ``ARMLAB_*``); missing
        tokens are generated (``app.state.tokens``; ``armlab serve`` prints them)
    controllers : the controllers package (``make_controller``, ``controller_names``);
        default ``import controllers``
    warm_loop : keep one spawned loop process waiting, so experiments start quickly
    """
    settings = settings if settings is not None else Settings()
    settings, generated = with_tokens(settings)
    if generated:
        log.info("tokens were generated (none in the settings)")
    ctl = _controllers_module(controllers)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        import asyncio

        from server.process import warm_controllers
        from server.stream import TelemetryHub

        from server.lag import LoopLagProbe

        import sys

        loop = asyncio.get_running_loop()
        # the event loop makes a system call per socket write and waits for the GIL after each one: with a
        # CPU-bound worker thread (an analysis, an import) that wait is the switch interval, 5 ms by default
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, 0.001))
        app.state.lag = LoopLagProbe(window_s=settings.lag_window_s).start(loop)
        loop.run_in_executor(None, warm_controllers)   # the first start is quicker
        from server.monitor import warm as warm_monitor

        loop.run_in_executor(None, warm_monitor)       # and its model monitor's first set-up

        store = recordings = None
        if sessions_available():
            from sessions.store import SessionStore

            from sessions.store import StoreUnavailable

            # an unreachable database does not stop the server: recordings spool, routes answer 503
            store = await asyncio.to_thread(SessionStore.from_url, settings.database_url, settings.data_dir,
                                            allow_unavailable=True)
            try:   # after storing what crashed recorders spooled
                crashed = await asyncio.to_thread(store.mark_unfinished_crashed)
                if crashed:
                    log.warning("%d session(s) left open by a previous run marked 'crashed'", len(crashed))
            except StoreUnavailable as exc:
                log.warning("session store unavailable at start-up (%s): recovery runs when it is back", exc.reason)
            if settings.record_sessions:
                from server.recording import Recordings

                recordings = Recordings(store, buffer_seconds=settings.loop.ring_seconds)
        app.state.store = store

        def hub(exp: Any) -> TelemetryHub:
            exp.hub = TelemetryHub(exp, settings.stream.queue_messages)
            return exp.hub

        from server.analysis_jobs import AnalysisJobs
        from server.monitor import monitor_factory

        factories = [hub] + ([recordings] if recordings is not None else []) + [monitor_factory]
        app.state.analysis_jobs = (AnalysisJobs(lambda: app.state.store, nice=settings.worker_nice)
                                   if store is not None else None)
        from server.imports import ImportWorker

        app.state.imports = ImportWorker(settings.worker_nice) if store is not None else None
        from server.workers import RequestWorker

        app.state.identify = RequestWorker("identification", settings.worker_nice, ("analysis.identify",),
                                           lost="the identification was lost")
        manager = ExperimentManager(settings, await asyncio.to_thread(load_rigs, settings), ctl, factories,
                                    warm=warm_loop)
        app.state.manager = manager
        from server.routes.estop import EstopServer

        estop_server = await asyncio.to_thread(   # a process of its own: start-up is its imports, off the loop
            EstopServer(manager, app.state.tokens, loop, settings.host, settings.estop_port,
                        web_port=settings.port, origins=settings.estop_origins).start)
        app.state.estop_server = estop_server
        from server.view3d import open_view3d   # the 3D view (viser on loopback; /viser/ relays to it)

        view3d = await asyncio.to_thread(open_view3d, settings, {n: r for n, (r, _) in manager.rigs.items()})
        if view3d is not None:
            manager.consumer_factories.append(view3d.consumer)
        app.state.view3d = view3d
        try:
            yield
        finally:
            if view3d is not None:
                app.state.view3d = None
                await asyncio.to_thread(view3d.close)
            app.state.estop_server = None
            await asyncio.to_thread(estop_server.close)
            await manager.close()
            app.state.lag.stop()
            sys.setswitchinterval(switch)
            if app.state.analysis_jobs is not None:
                app.state.analysis_jobs.close()
            if app.state.imports is not None:
                app.state.imports.close()
                app.state.imports = None
            app.state.identify.close()
            app.state.identify = None
            if recordings is not None:
                recordings.join()
            if store is not None:
                app.state.store = None
                store.close()

    app = FastAPI(title="armlab lab server", version=__version__, lifespan=lifespan,
                  description="Real-time control of the flexible arm and the Chula 2 SCARA (docs/server.md).")
    app.state.settings = settings
    app.state.tokens = Tokens(settings.operator_token, settings.viewer_token)

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError) -> JSONResponse:
        return JSONResponse({"detail": _safe(_input_error_detail(exc))}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{k: v for k, v in e.items() if k in ("loc", "msg", "type", "input", "ctx")} for e in exc.errors()]
        return JSONResponse({"detail": _safe(errors)}, status_code=422)

    @app.exception_handler(Conflict)
    async def _conflict(request: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(NotFound)
    async def _not_found(request: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(DeviceError)
    async def _device(request: Request, exc: DeviceError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503)

    if sessions_available():
        from sessions.store import StoreUnavailable

        @app.exception_handler(StoreUnavailable)
        async def _store_down(request: Request, exc: StoreUnavailable) -> JSONResponse:
            st = app.state.store
            return JSONResponse({"detail": f"the session store is unavailable: {exc.reason}",
                                 "store": st.health() if st is not None else None}, status_code=503,
                                headers={"Retry-After": "2"})

    from server.analysis_jobs import JobNotFound
    from server.routes import analysis, drivers, effects, estop, experiments, identify, rigs, status, telemetry, viser

    @app.exception_handler(JobNotFound)
    async def _no_job(request: Request, exc: JobNotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    for r in (status.router, rigs.router, drivers.router, experiments.router, estop.router, telemetry.router,
              viser.router, analysis.router, effects.router, identify.router):
        app.include_router(r)
    app.state.store = None
    app.state.view3d = None
    app.state.lag = None
    app.state.estop_server = None
    app.state.analysis_jobs = None
    app.state.imports = None
    app.state.identify = None
    app.state.programmes = {}
    if sessions_available() and importlib.util.find_spec("sessions.api") is not None:
        from sessions.api import make_router
        from sessions.importer import import_measurement

        from server.auth import require_operator, require_viewer

        def importer(*args: Any, **kw: Any) -> str:   # the lifespan's import worker (server.imports)
            run = app.state.imports or import_measurement
            return run(*args, **kw)

        # the lifespan opens the store after the routes exist: the router asks for it per request
        app.include_router(make_router(lambda: app.state.store, require_viewer, require_operator,
                                       software_version=__version__, importer=importer))

    frontend = settings.frontend_dir or REPO_FRONTEND
    if (frontend / "index.html").is_file():
        from fastapi.staticfiles import StaticFiles

        @app.middleware("http")
        async def token_cookie(request: Request, call_next):
            """``/?token=…`` (the start-up URL) leaves the token in a same-site cookie."""
            response = await call_next(request)
            token = request.query_params.get("token")
            if request.url.path == "/" and app.state.tokens.role(token):
                response.set_cookie(COOKIE, token, samesite="strict", httponly=False, path="/")
            return response

        app.mount("/", StaticFiles(directory=frontend, html=True), name="frontend")
    return app
