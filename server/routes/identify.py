"""Identification on recorded sessions, and rig-file versions (issue 9; docs/identify.md).

``POST /api/identify/sessions/{id}``      identify the rig from a session (viewer)
``GET  /api/identify/thesis-shapes``      the thesis's 25-trial mode-shape tables against a rig's model (viewer)
``GET  /api/rig-versions/{name}``         stored versions of a rig, newest first (viewer)
``GET  /api/rig-versions/{name}/{digest}`` one version's TOML and metadata (viewer)
``POST /api/rig-versions/{name}``         accept corrections (and user effects, spec §3.2) into a new version (operator)

A session keeps the rig TOML and digest it ran with; accepting a correction
writes a new version under ``settings.data_dir/rigs`` (``analysis.identify.versions``)
and never touches a stored session. Bad input is a 422 through the app's
``InputError`` handler; an unknown session or version a 404.
"""

from __future__ import annotations

import difflib
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field, StrictInt, StrictStr

from plant.effects.user import load_effects
from plant.rig import dumps_rig, loads_rig
from server.auth import Operator, Viewer
from server.experiments import json_response
from server.routes.deps import Num, responses

router = APIRouter(tags=["identify"])


class IdentifyBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    method: Literal["auto", "free", "sweep", "ramp"] = "auto"
    hub: Literal["auto", "free", "locked"] = "auto"
    structure: Literal["auto", "motor", "arm"] = "auto"
    max_modes: StrictInt = Field(6, ge=1, le=12)
    t0: Num | None = Field(None, ge=-1e9, le=1e9, description="analyse from this time (s, session clock)")
    t1: Num | None = Field(None, ge=-1e9, le=1e9, description="…up to this time (s)")


class AcceptBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    updates: dict[str, StrictInt | Num | StrictStr | list[Num]] = Field(default_factory=dict, max_length=200, description="dotted rig keys → new values, e.g. {'tip.mass': 0.13}")
    session_id: str | None = Field(None, description="base: the rig version this session ran with")
    base_digest: str | None = Field(None, description="base: a stored version (default: the current one)")
    note: str = Field("", max_length=2000)
    effects: str | None = Field(None, max_length=20000,
                                description="user effects (spec §3.2 file text) to store as the version's [effect.NAME] tables")


def _store(request: Request) -> Any:
    store = getattr(request.app.state, "store", None)
    if store is None:
        raise HTTPException(503, "the session store is not open (sessions are not recorded on this server)")
    return store


def _versions(request: Request):
    from analysis.identify.versions import RigVersions

    return RigVersions(request.app.state.settings.data_dir / "rigs")


def _session(request: Request, session_id: str) -> dict[str, Any]:
    from sessions.store import SessionNotFound

    try:
        return _store(request).get_session(session_id)
    except SessionNotFound:
        raise HTTPException(404, f"no session {session_id!r}") from None


def session_record(store: Any, info: dict[str, Any], t0: float | None = None, t1: float | None = None):
    """The session's samples as a measurement Record on the scheduled sample times.

    A live session's ``t`` is when each cycle ran; ``t − lateness`` is the
    cycle's deadline, uniformly spaced, as the CSV download gives it; a
    simulator's samples are one period apart per cycle
    (:func:`server.analysis_jobs.sample_times`).
    """
    from plant.measurement import record_from_arrays

    names, data = store.read_samples(info["id"], t0, t1)
    if len(data) == 0:
        raise HTTPException(422, [{"loc": ["body", "t0"], "msg": "no samples in the chosen time range", "type": "value_error"}])
    from server.analysis_jobs import sample_times

    col = {c: data[:, j] for j, c in enumerate(names)}
    rate = info.get("rate_hz") or 0.0
    t = sample_times(info.get("driver"), col, 1.0 / rate) if rate > 0 else col["t"] - col.get("lateness", 0.0)
    col.pop("t")
    keep = {c: v for c, v in col.items() if c not in ("cycle", "period", "lateness") and np.all(np.isfinite(v))}
    return record_from_arrays(t, keep, {"session": info["id"]})


def identify_task(store_url: str, info: dict[str, Any], body: dict[str, Any]) -> bytes:
    """In the identification worker process: :func:`identify_stored` on the store at ``store_url``."""
    from server.workers import worker_store

    return identify_stored(worker_store(store_url), info, body)


def identify_stored(store: Any, info: dict[str, Any], body: dict[str, Any]) -> bytes:
    """Identify the rig from a stored session (``info``: its row; ``body``: an IdentifyBody's fields).

    Returns the JSON answer, encoded where it is computed (a big answer is milliseconds of GIL)."""
    from analysis.identify import identify

    rig = loads_rig(info["rig_toml"], source=f"session {info['id']}")
    rec = session_record(store, info, body["t0"], body["t1"])
    out = identify(rig, rec, method=body["method"], hub=body["hub"], structure=body["structure"],
                   max_modes=body["max_modes"])
    out["session_id"] = info["id"]
    out["session_rig_digest"] = info.get("rig_digest")
    return json_response(out).body


@router.post("/api/identify/sessions/{session_id}", responses=responses(400, 401, 404, 422, 429, 503), summary="Identify the rig from a recorded session")
def identify_session(session_id: str, request: Request, _: Viewer,
                     body: Annotated[IdentifyBody, Body()] = IdentifyBody()) -> dict[str, Any]:
    """Runs in a worker process (``app.state.identify``, issue 13); 429 when four already wait for it."""
    info = _session(request, session_id)
    if not info.get("rig_toml"):
        raise HTTPException(422, f"session {session_id} has no rig file stored")
    worker = getattr(request.app.state, "identify", None)
    if worker is None:   # no lifespan ran (an app built but not started): the same work, here
        data = identify_stored(_store(request), info, body.model_dump())
    else:
        data = worker.run(identify_task, _store(request).url, info, body.model_dump())
    return Response(data, media_type="application/json")


@router.get("/api/identify/thesis-shapes", responses=responses(401, 404, 422), summary="Thesis mode-shape tables (25 trials) against a rig's model")
def thesis_shapes(request: Request, _: Viewer,
                  rig: Annotated[str | None, Query(description="a rig the server knows")] = None) -> list[dict[str, Any]]:
    from analysis.identify.common import jsonable
    from analysis.identify.shapes import thesis_tables

    r = None
    if rig is not None:
        known = request.app.state.manager.rigs
        if rig not in known:
            raise HTTPException(404, f"no rig {rig!r}; known: {', '.join(sorted(known))}")
        r = known[rig][0]
        if r.kind != "flexible_arm":
            raise HTTPException(422, f"rig {rig!r} is a {r.kind}; mode shapes need a flexible_arm rig")
    return json_response(jsonable(thesis_tables(r)))


@router.get("/api/rig-versions/{name}", responses=responses(401, 422), summary="Stored versions of a rig, newest first")
def list_versions(name: str, request: Request, _: Viewer) -> dict[str, Any]:
    return {"name": name, "versions": _versions(request).list(name),
            "current": _versions(request).current_digest(name)}


@router.get("/api/rig-versions/{name}/{digest}", responses=responses(401, 404, 422), summary="One rig version: TOML and metadata")
def get_version(name: str, digest: str, request: Request, _: Viewer) -> dict[str, Any]:
    from analysis.identify.versions import VersionNotFound

    try:
        rig, meta = _versions(request).get(name, digest)
    except VersionNotFound as exc:
        raise HTTPException(404, str(exc)) from None
    return {**meta, "toml": dumps_rig(rig)}


@router.post("/api/rig-versions/{name}", status_code=201, responses=responses(400, 401, 403, 404, 422), summary="Accept corrections into a new rig version")
def accept(name: str, body: AcceptBody, request: Request, who: Operator) -> dict[str, Any]:
    from analysis.identify.versions import VersionNotFound

    vs = _versions(request)
    source: dict[str, Any] = {"user": who.role}
    if body.session_id:
        info = _session(request, body.session_id)
        base = loads_rig(info["rig_toml"], source=f"session {body.session_id}")
        source.update(session_id=body.session_id, session_rig_digest=info.get("rig_digest"))
    elif body.base_digest:
        try:
            base, _ = vs.get(name, body.base_digest)
        except VersionNotFound as exc:
            raise HTTPException(404, str(exc)) from None
    else:
        cur = vs.current(name)
        known = request.app.state.manager.rigs
        if cur is None and name not in known:
            raise HTTPException(404, f"no rig {name!r}; known: {', '.join(sorted(known))}")
        base = cur[0] if cur is not None else known[name][0]
    if base.name != name:
        raise HTTPException(422, [{"loc": ["body", "session_id"], "type": "value_error",
                                   "msg": f"the base rig is {base.name!r}, not {name!r}"}])
    effects = load_effects(body.effects, base.kind, source="effects") if body.effects else []
    new, meta = vs.accept(base, body.updates, note=body.note, source=source, effects=effects)
    old_text, new_text = dumps_rig(base), dumps_rig(new)
    diff = "".join(difflib.unified_diff(old_text.splitlines(True), new_text.splitlines(True),
                                        f"{name}.{meta['parent']}.toml", f"{name}.{meta['digest']}.toml"))
    return {**meta, "toml": new_text, "diff": diff}
