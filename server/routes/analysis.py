"""Analysis in the dashboard: jobs on sessions, the effect switches, the live monitor,
guided programmes and the mode-shape check.

Reading and analysing need any token (an analysis moves nothing); starting a
guided programme moves the rig and needs the operator's.
"""

from __future__ import annotations

from typing import Any

from contextlib import contextmanager

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field

from plant.errors import InputError
from server.auth import Operator, Viewer
from server.experiments import json_response
from server.routes.deps import ExperimentDep, Manager, Num, responses

router = APIRouter(tags=["analysis"])


@contextmanager
def _session_404():
    """An unknown session id is a 404 naming it, never a 500."""
    try:
        from sessions.store import SessionNotFound
    except ImportError:  # pragma: no cover - sessions always ship with the server
        yield
        return
    try:
        yield
    except SessionNotFound as exc:
        raise HTTPException(status_code=404, detail=str(exc)) from None


def _jobs(request: Request):
    jobs = getattr(request.app.state, "analysis_jobs", None)
    if jobs is None:
        raise InputError("analysis is not available on this server (no session store)")
    return jobs


class EffectIn(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    effect: str = Field(..., min_length=1, max_length=64, description="an effect id of spec §3")
    params: dict[str, Any] = Field(default_factory=dict, description="the effect's parameters (spec §3 units)")


class SimulateIn(BaseModel):
    """The model with exactly these effects on top of the nominal one (the dashboard's switches)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"effects": [{"effect": "hub_coulomb_friction", "params": {"torque": 0.05}}]}]})

    effects: list[EffectIn] = Field(default_factory=list, max_length=12)
    user_effects: str | None = Field(None, max_length=20000,
                                     description="the file (spec §3.2) of the user: effects named in effects")


class ProgrammeIn(BaseModel):
    """Start a guided experiment: the programme for ``effect`` (or the one named ``programme``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"rig": "flexarm-default", "effect": "hub_coulomb_friction"}]})

    rig: str = Field(..., min_length=1, max_length=200)
    effect: str | None = Field(None, max_length=64)
    programme: str | None = Field(None, max_length=64)
    driver: str = Field("sim", min_length=1, max_length=100)
    driver_options: dict[str, Any] = Field(default_factory=dict)
    controller: str | None = Field(None, max_length=100, description="override the programme's controller")
    time_scale: Num = Field(1.0, ge=0.1, le=1.0, description="run the programme this much faster in time")


class AnalysisIn(BaseModel):
    """Optional body of an analysis request: user effects (spec §3.2) to fit beside the library."""

    model_config = ConfigDict(extra="forbid")

    effects: str | None = Field(None, max_length=20000,
                                description="a user effect file's TOML text ([effect.NAME] tables, spec §3.2)")


def _version_effects(request: Request, session_id: str) -> list:
    """The user effects of the current version of the session's rig (``/api/rig-versions``): a user effect
    saved into a rig version is where every later analysis of that rig starts (the session's own rig file,
    as run, brings its effects too: ``analysis.api.analyze``)."""
    from analysis.identify.versions import RigVersions
    from plant.effects.user import rig_effects

    store = getattr(request.app.state, "store", None)
    if store is None:
        return []
    info = store.get_session(session_id)
    try:
        current = RigVersions(request.app.state.settings.data_dir / "rigs").current(str(info["rig"]))
    except InputError:   # a rig name that cannot be a version's file name has no versions
        return []
    if current is None or current[0].kind != info.get("rig_kind", current[0].kind):
        return []
    return rig_effects(current[0])


def _register(res, text: str | None) -> None:
    """Register the user effects a switch names (their file comes with it: a stored result survives restarts)."""
    if text:
        from plant.effects import register_user
        from plant.effects.user import load_effects

        register_user(load_effects(text, res.rig.kind, source="user_effects"))


@router.post("/api/sessions/{session_id}/analysis", status_code=status.HTTP_202_ACCEPTED,
             responses=responses(400, 401, 404, 422, 429, 503),
             summary="analyse a session (live or imported): returns a job")
def start_analysis(session_id: str, request: Request, who: Viewer, body: AnalysisIn | None = None) -> dict[str, Any]:
    """The operator's result is stored with the session; a viewer's is shown but not stored.

    ``body.effects``: user effects (spec §3.2) fitted beside the library."""
    from plant.effects.user import load_effects, merge_effects
    from server.analysis_jobs import QueueFull

    user = load_effects(body.effects, source="effects") if body and body.effects else []  # 422 naming the token
    with _session_404():
        user = merge_effects(_version_effects(request, session_id), user)
        try:
            return _jobs(request).start(session_id, keep=who.is_operator, user_effects=user).view()
        except QueueFull as exc:
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, str(exc), headers={"Retry-After": "10"}) from None


@router.get("/api/analysis/{job_id}", responses=responses(401, 404, 422), summary="progress of an analysis job, then its result (spec §3)")
def get_job(job_id: str, request: Request, _: Viewer) -> dict[str, Any]:
    return json_response(_jobs(request).get(job_id).view())   # a whole result: encoded in this thread


@router.get("/api/analysis/{job_id}/series", responses=responses(401, 404, 422, 503), summary="curves to plot: measured, nominal and final model, residuals")
def job_series(job_id: str, request: Request, _: Viewer, points: int = 3000) -> dict[str, Any]:
    jobs = _jobs(request)
    job = jobs.get(job_id)
    if job.state != "done":
        raise InputError(f"analysis job {job_id[:8]} is {job.state}; the curves come when it is done")
    with _session_404():
        res = jobs.result_for(job.session_id)
    out = res.series(max_points=max(200, min(points, 20000)))
    out["failures"] = {"baseline": res.failures(res.discovery.baseline), "final": res.failures(res.discovery.final),
                       "free_run": res.judgement.free_run["failures"]}
    out["ladder"] = job.result.get("ladder", []) if job.result else []
    return json_response(out)


@router.post("/api/sessions/{session_id}/simulate", responses=responses(400, 401, 404, 422, 503), summary="the model with these effects: curves and error")
def simulate(session_id: str, body: SimulateIn, request: Request, _: Viewer) -> dict[str, Any]:
    from analysis.api import simulate_choice
    from plant.effects import Effect, apply_effects

    with _session_404():
        res = _jobs(request).result_for(session_id)
    _register(res, body.user_effects)
    effects = [Effect(e.effect, e.params) for e in body.effects]
    apply_effects(res.rig, effects)  # 422 naming the effect and parameter before anything runs
    return json_response(simulate_choice(res, effects))


@router.post("/api/sessions/{session_id}/ghost", responses=responses(400, 401, 403, 404, 422, 503), summary="draw the model with these effects as the 3D view's ghost (operator)")
def ghost(session_id: str, body: SimulateIn, request: Request, _: Operator) -> dict[str, Any]:
    """While the session is replayed, the 3D view draws this model translucent beside the measured arm.

    The 3D view is one scene that everyone following the session sees, so only
    the operator sets its ghost; a viewer compares models on the curves
    (``/simulate``), which change nothing for anyone else.
    """
    from analysis.api import ghost_states
    from plant.effects import Effect, apply_effects

    view = getattr(request.app.state, "view3d", None)
    if view is None:
        raise InputError("the 3D view is not running on this server")
    with _session_404():
        res = _jobs(request).result_for(session_id)
    _register(res, body.user_effects)
    effects = [Effect(e.effect, e.params) for e in body.effects]
    apply_effects(res.rig, effects)
    kind, t, states = ghost_states(res, effects)
    label = "model" + (" + " + ", ".join(e.id for e in effects) if effects else " (nominal)")
    view.set_ghost(kind, t, states, session=session_id, label=label)
    return {"session": session_id, "label": label, "samples": int(len(t))}


@router.get("/api/experiments/{experiment_id}/monitor", responses=responses(401, 404), summary="the live model monitor of a run")
def monitor(_: Viewer, exp: ExperimentDep) -> dict[str, Any]:
    mon = getattr(exp, "monitor", None)
    if mon is None:
        return {"state": "off", "message": "no model monitor on this run"}
    return mon.view()


@router.get("/api/guided", responses=responses(401, 404, 422), summary="guided experiments for a rig: which run exposes which effect")
def guided(rig: str, manager: Manager, _: Viewer) -> list[dict[str, Any]]:
    from analysis.guided import programmes

    r, _src = manager.rig(rig)
    return [p.to_json() for p in programmes(r)]


@router.post("/api/programmes", status_code=status.HTTP_201_CREATED,
             responses=responses(400, 401, 403, 404, 409, 422, 503), summary="run a guided experiment, then analyse it")
async def start_programme(body: ProgrammeIn, request: Request, manager: Manager, who: Operator) -> dict[str, Any]:
    import asyncio

    from analysis.guided import programme_for
    from server.programmes import ProgrammeRun, run_programme

    def plan_programme():   # rig-version files and the programme's design: a worker thread's job
        rig, _src = manager.rig(body.rig)
        prog = programme_for(rig, body.effect, body.programme)
        return prog.scaled(body.time_scale) if body.time_scale != 1.0 else prog

    prog = await asyncio.to_thread(plan_programme)
    exp = await manager.start({"rig": body.rig, "driver": body.driver, "driver_options": body.driver_options,
                               "controller": body.controller or prog.controller}, who.role)
    run = ProgrammeRun(exp, prog)
    request.app.state.programmes[exp.id] = run
    jobs = getattr(request.app.state, "analysis_jobs", None)
    run.task = asyncio.get_running_loop().create_task(run_programme(run, manager, jobs))
    return run.view()


@router.get("/api/programmes/{experiment_id}", responses=responses(401, 404), summary="a guided experiment's progress and its analysis job")
def get_programme(experiment_id: str, request: Request, _: Viewer) -> dict[str, Any]:
    from server.experiments import NotFound

    run = request.app.state.programmes.get(experiment_id)
    if run is None:
        raise NotFound(experiment_id)
    out = run.view()
    jobs = getattr(request.app.state, "analysis_jobs", None)
    if run.job_id and jobs is not None:
        job = jobs.get(run.job_id)
        out["analysis"] = job.view(with_result=False)
        if job.state in ("done", "failed"):
            run.state = "done" if job.state == "done" else "failed"
            out["state"] = run.state
    return out


@router.get("/api/modeshapes", responses=responses(401, 404, 422), summary="the thesis's measured mode shapes against the model's")
def modeshapes(manager: Manager, _: Viewer, table: str | None = None, rig: str | None = None) -> Any:
    from analysis.modeshapes import all_tables, compare, curve

    r = manager.rig(rig)[0] if rig else None
    if r is not None and r.kind != "flexible_arm":
        raise InputError(f"rig = {rig!r}: mode shapes need a flexible_arm rig")
    names = [table] if table else all_tables()
    try:
        return json_response([{**compare(n, r), "curve": curve(n, r)} for n in names])
    except KeyError as exc:
        raise InputError(f"table = {table!r}: {exc.args[0]}") from None
