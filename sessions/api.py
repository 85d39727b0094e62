"""REST routes for sessions: list, read, download, import, delete.

``make_router(store, require_viewer, require_operator)`` returns a FastAPI
router; the server includes it in ``create_app`` with its own auth
dependencies. Reading needs the viewer dependency, importing and deleting the
operator's. Bad input is a 422 whose ``detail`` names the file, the line and
the column; an unknown session is a 404; deleting a session that is still
recording is a 409.
"""

from __future__ import annotations

import logging
from datetime import datetime
from typing import Annotated, Any, Callable, Literal

import numpy as np
import sqlalchemy as sa
from fastapi import APIRouter, Depends, File, Form, HTTPException, Query, Request, UploadFile
from fastapi.routing import APIRoute
from fastapi.responses import JSONResponse, Response, StreamingResponse

from plant.errors import InputError, MeasurementError, RigError
from sessions import export as exporter
from sessions.importer import import_measurement
from sessions.store import SessionNotFound, SessionStore, StoreUnavailable

log = logging.getLogger(__name__)

MAX_UPLOAD_BYTES = 256 * 2**20
MAX_POINTS = 20000
#: s: the bound on a time in a query (about 31 years: any session clock; NaN, ±inf and 1e308 are 422s)
MAX_TIME_S = 1e9


_ERRORS = {
    400: "the body is not multipart form data",
    401: "missing or invalid token (asked before anything is looked up)",
    403: "the viewer token on a route that needs the operator's",
    404: "no such session",
    409: "the session is still recording",
    413: "the upload is larger than the limit",
    422: "invalid input: each error names the field (or file, line and column), the value and the rule",
    503: "the session store is not open or not reachable",
}


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: its error codes, documented in the OpenAPI (``detail``: text or a list)."""
    schema = {"type": "object", "properties": {"detail": {"anyOf": [{"type": "string"},
                                                                     {"type": "array", "items": {"type": "object"}}]}}}
    return {c: {"description": _ERRORS[c], "content": {"application/json": {"schema": schema}}} for c in codes}


def input_error_detail(exc: InputError, field: str) -> list[dict[str, Any]]:
    """A 422 ``detail`` (FastAPI's list-of-errors shape) for a rig or measurement error."""
    d: dict[str, Any] = {"loc": ["body", field], "msg": str(exc), "type": "input_error"}
    if isinstance(exc, MeasurementError):
        d.update(type="measurement_error", line=exc.line, column=exc.column)
    elif isinstance(exc, RigError):
        d.update(type="rig_error", key=exc.key, rule=exc.rule)
    return [d]


def bounded_route(limit: int) -> type[APIRoute]:
    """A route class that refuses a request body over ``limit`` bytes (plus multipart framing) with 413
    *before* the body is parsed: FastAPI spools a whole multipart upload to disk before any
    dependency runs, so a check in the handler would come after an unbounded upload was stored.
    A declared ``Content-Length`` is checked at once; a chunked body is counted as it arrives."""
    slack = 64 * 1024   # multipart boundaries and part headers

    def too_large() -> HTTPException:
        return HTTPException(413, f"upload larger than {limit // 2**20} MiB ({limit} bytes); split the measurement")

    class Bounded(APIRoute):
        def get_route_handler(self):
            handler = super().get_route_handler()

            async def bounded(request: Request):
                declared = request.headers.get("content-length")
                if declared is not None and (not declared.isdigit() or int(declared) > limit + slack):
                    raise too_large()
                seen = 0
                receive = request.receive

                async def counting():
                    nonlocal seen
                    msg = await receive()
                    seen += len(msg.get("body", b""))
                    if seen > limit + slack:
                        raise too_large()
                    return msg

                return await handler(Request(request.scope, counting, request._send))

            return bounded

    return Bounded


def _json_column(x: np.ndarray) -> list[float | None]:
    """A float column as a JSON-ready list: finite values as floats, NaN and ±inf as ``None`` (null)."""
    ok = np.isfinite(x)
    if ok.all():
        return x.tolist()
    return [v if f else None for v, f in zip(x.tolist(), ok.tolist())]


def make_router(store: SessionStore | Callable[[], SessionStore | None], require_viewer: Callable,
                require_operator: Callable, *, max_upload_bytes: int = MAX_UPLOAD_BYTES,
                software_version: str | None = None,
                importer: Callable[..., str] = import_measurement) -> APIRouter:
    """The ``/api/sessions`` routes on ``store``.

    Parameters
    ----------
    store : the session store, or a function returning it at request time
        (e.g. ``lambda: app.state.store`` when the app's lifespan opens it);
        while that returns None every route answers 503
    require_viewer, require_operator : FastAPI dependencies that raise 401/403
        for a missing or insufficient token; what the operator's returns names
        the importing user (a string, or its ``name`` or ``role``)
    max_upload_bytes : larger uploads are refused with 413
    importer : called as :func:`sessions.importer.import_measurement` is (store, rig bytes, CSV
        bytes, keywords) to validate and store an upload; the server passes one that runs it in
        a worker process. An ``HTTPException`` it raises is the answer
    """
    # 503: the store is not open, or unreachable (sessions.store.StoreUnavailable, mapped by the app)
    router = APIRouter(prefix="/api/sessions", tags=["sessions"],
                       responses={503: {"description": "the session store is unavailable; `detail` says why"}})
    # plain Depends defaults: the dependencies are local to this factory, so a
    # string annotation (from __future__) naming them could not be resolved
    viewer, operator = Depends(require_viewer), Depends(require_operator)

    def the_store() -> SessionStore:
        st = store() if callable(store) else store
        if st is None:
            raise HTTPException(503, "the session store is not open (sessions are not recorded on this server)")
        return st

    def get_or_404(session_id: str) -> dict[str, Any]:
        try:
            return the_store().get_session(session_id)
        except SessionNotFound:
            raise HTTPException(404, f"no session {session_id!r}") from None

    @router.get("", responses=_responses(401, 422, 503), summary="List sessions, newest first")
    def list_sessions(_: Any = viewer, rig: str | None = None,
                      kind: Literal["live", "imported", "replay"] | None = None,
                      since: datetime | None = Query(None, description="started at or after (ISO 8601)"),
                      until: datetime | None = Query(None, description="started before (ISO 8601)"),
                      limit: int = Query(50, ge=1, le=500), offset: int = Query(0, ge=0)) -> dict[str, Any]:
        items, total = the_store().list_sessions(rig=rig, kind=kind, since=since, until=until, limit=limit,
                                           offset=offset)
        return {"items": items, "total": total, "limit": limit, "offset": offset}

    @router.get("/{session_id}", responses=_responses(401, 404, 503), summary="One session's metadata, gaps, events and analyses")
    def get_session(session_id: str, _: Any = viewer) -> dict[str, Any]:
        info = get_or_404(session_id)
        info["events"] = the_store().events(session_id)
        return info

    @router.get("/{session_id}/samples", responses=_responses(401, 404, 422, 503), summary="Samples as JSON columns, decimated to max_points")
    def samples(session_id: str, _: Any = viewer,
                t0: float | None = Query(None, allow_inf_nan=False, ge=-MAX_TIME_S, le=MAX_TIME_S,
                                         description="from this time (s, session clock); finite"),
                t1: float | None = Query(None, allow_inf_nan=False, ge=-MAX_TIME_S, le=MAX_TIME_S,
                                         description="up to this time (s); finite"),
                channels: str | None = Query(None, description="comma-separated; default all"),
                max_points: int = Query(2000, ge=2, le=MAX_POINTS)) -> dict[str, Any]:
        info = get_or_404(session_id)
        names = list(info["channels"] or [])
        want = names if not channels else [c.strip() for c in channels.split(",") if c.strip()]
        unknown = [c for c in want if c not in names]
        if unknown:
            raise HTTPException(422, [{"loc": ["query", "channels"], "msg": f"unknown channel {unknown[0]!r}; "
                                       f"the session has {', '.join(names)}", "type": "value_error"}])
        # the step comes from the expected count, so the session is read once, chunk by chunk
        n_est = info["n_samples"]
        if (t0 is not None or t1 is not None) and info["rate_hz"] and info["duration"]:
            lo = info["t_first"] if t0 is None else max(t0, info["t_first"])
            hi = info["t_last"] if t1 is None else min(t1, info["t_last"])
            n_est = min(n_est, max(0, int(max(0.0, hi - lo) * info["rate_hz"]) + 1))
        step = max(1, -(-n_est // max_points))
        idx = [names.index(c) for c in want]
        parts, seen = [], 0
        for b in the_store().iter_chunks(session_id, t0, t1):
            first = (-seen) % step
            parts.append(b[first::step][:, idx])
            seen += len(b)
        data = np.concatenate(parts) if parts else np.empty((0, len(idx)))
        # a rendered response: FastAPI would encode a returned dict of up to 20,000 × channels floats on
        # the event loop; this route runs in a worker thread, so the encoding happens there
        # A non-finite sample (an estimate with no estimator is NaN) is sent as JSON null: json refuses NaN
        return JSONResponse({"id": info["id"], "step": step, "n": seen,
                             "columns": {c: _json_column(data[:, j]) for j, c in enumerate(want)}})

    @router.get("/{session_id}/download", responses=_responses(401, 404, 422, 503), summary="Download as CSV (spec format), Parquet, MAT or the rig TOML")
    def download(session_id: str, _: Any = viewer,
                 format: Literal["csv", "parquet", "mat", "toml"] = "csv") -> Response:
        get_or_404(session_id)
        try:
            chunks, media, name = exporter.export(the_store(), session_id, format)
        except exporter.ExportError as exc:
            raise HTTPException(404 if format == "toml" else 422, str(exc)) from None
        return StreamingResponse(chunks, media_type=media,
                                 headers={"Content-Disposition": f'attachment; filename="{name}"'})

    def bounded_post(path: str, **kw):
        def deco(fn):
            router.add_api_route(path, fn, methods=["POST"], route_class_override=bounded_route(max_upload_bytes),
                                 **kw)
            return fn
        return deco

    @bounded_post("/import", status_code=201, responses=_responses(400, 401, 403, 413, 422, 503), summary="Import a rig TOML and a measurement CSV as a session")
    def import_session(measurement: Annotated[UploadFile, File(description="measurement CSV")],
                       rig: Annotated[UploadFile | None, File(description="rig TOML")] = None,
                       rig_name: Annotated[str | None, Form(description="or a built-in rig's name")] = None,
                       who: Any = operator) -> JSONResponse:
        from plant.rig import builtin_rig_names, builtin_rig_path

        if rig is None and not rig_name:
            raise HTTPException(422, [{"loc": ["body", "rig"], "msg": "upload a rig TOML (field 'rig') or name a "
                                       f"built-in rig (field 'rig_name': {', '.join(builtin_rig_names())})",
                                       "type": "missing"}])
        if rig is not None:
            rig_bytes, rig_source = _read(rig, max_upload_bytes), rig.filename or "rig.toml"
        elif rig_name in builtin_rig_names():
            rig_bytes, rig_source = builtin_rig_path(rig_name).read_bytes(), f"{rig_name}.toml"
        else:
            raise HTTPException(422, [{"loc": ["body", "rig_name"], "msg": f"no built-in rig {rig_name!r} "
                                       f"(built-in: {', '.join(builtin_rig_names())})", "type": "value_error"}])
        csv_bytes = _read(measurement, max_upload_bytes)
        csv_source = measurement.filename or "measurement.csv"
        try:
            sid = importer(the_store(), rig_bytes, csv_bytes, user=_user(who),
                           rig_source=rig_source, csv_source=csv_source, software_version=software_version)
        except RigError as exc:
            return JSONResponse({"detail": input_error_detail(exc, "rig")}, status_code=422)
        except InputError as exc:
            return JSONResponse({"detail": input_error_detail(exc, "measurement")}, status_code=422)
        except (StoreUnavailable, HTTPException):
            raise                  # 503 with the reason (the app's handler); the importer's own answer
        except sa.exc.SQLAlchemyError:
            log.exception("import of %s: the store failed", csv_source)
            raise HTTPException(503, "the session store failed; nothing was imported (try again)") from None
        except Exception as exc:   # a file the parsers did not foresee: still the file's fault, not a 500
            log.exception("import of %s failed", csv_source)
            return JSONResponse({"detail": [{"loc": ["body", "measurement"], "type": "unreadable",
                                             "msg": f"{csv_source}: cannot be read ({type(exc).__name__}: {exc})"}]},
                                status_code=422)
        return JSONResponse({"id": sid, "session": the_store().get_session(sid)}, status_code=201)

    @router.delete("/{session_id}", status_code=204, responses=_responses(401, 403, 404, 409, 503), summary="Delete a session (operator)")
    def delete_session(session_id: str, _: Any = operator) -> Response:
        info = get_or_404(session_id)
        if info["end_reason"] is None:
            raise HTTPException(409, f"session {session_id} is still recording; stop its experiment first")
        try:
            the_store().delete_session(session_id)
        except SessionNotFound:
            raise HTTPException(404, f"no session {session_id!r}") from None
        return Response(status_code=204)

    return router


def _user(who: Any) -> str | None:
    """A name for whoever the auth dependency returned (a string, or an object with a role)."""
    if isinstance(who, str):
        return who
    return getattr(who, "name", None) or getattr(who, "role", None)


def _read(upload: UploadFile, limit: int) -> bytes:
    data = upload.file.read(limit + 1)
    if len(data) > limit:
        raise HTTPException(413, f"{upload.filename or 'upload'}: larger than {limit // 2**20} MiB")
    return data
