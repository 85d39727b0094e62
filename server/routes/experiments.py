"""``/api/experiments``: start, list, stop, setpoint and gains.

Starting, stopping and every change need the operator token; reading needs
any token. Bad input is a 422 naming field, value and rule; nothing reaches
the loop before it has been validated here.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status
from pydantic import BaseModel, ConfigDict, Field, StrictBool

from server.auth import Operator, Viewer
from server.routes.deps import ExperimentDep, Manager, Num, responses

router = APIRouter(tags=["experiments"])


class ExperimentCreate(BaseModel):
    """A new experiment: rig, driver (and its options), controller (and gains or weights)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"rig": "flexarm-default", "driver": "sim", "controller": "lqr"}]})

    rig: str = Field(..., min_length=1, max_length=200, description="a name from GET /api/rigs")
    driver: str = Field("sim", min_length=1, max_length=100, description="a name from GET /api/drivers")
    controller: str = Field(..., min_length=1, max_length=100, description="a name from GET /api/rigs")
    driver_options: dict[str, Any] = Field(default_factory=dict, description="validated by the driver's schema")
    gains: dict[str, Any] | None = Field(None, description="controller gains (shapes per controller)")
    weights: dict[str, Any] | None = Field(None, description="design weights, e.g. {'Q': [...], 'R': [...]}")


class SetpointIn(BaseModel):
    """Arm ``{"theta"}``; SCARA ``{"theta1", "theta2", "d3"}`` or ``{"x", "y", "z"}`` (a straight line);
    optional ``duration`` (s): 0 a step, omitted the quickest smooth move within the torque budget."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"theta": 1.0}, {"theta": 0.5, "duration": 2.0}, {"x": 0.8, "y": 0.3, "z": 0.2}]})

    theta: Num | None = Field(None, description="hub angle, rad")
    theta1: Num | None = Field(None, description="joint 1, rad")
    theta2: Num | None = Field(None, description="joint 2, rad")
    d3: Num | None = Field(None, description="joint 3 (up), m")
    x: Num | None = Field(None, description="tool x, m")
    y: Num | None = Field(None, description="tool y, m")
    z: Num | None = Field(None, description="tool z, m")
    duration: Num | None = Field(None, ge=0, le=600, description="s; 0 = step, omitted = quickest smooth move")


class GainsIn(BaseModel):
    """Exactly one of ``gains`` or ``weights``; ``force`` accepts a set the controller warns about."""

    model_config = ConfigDict(extra="forbid")

    gains: dict[str, Any] | None = None
    weights: dict[str, Any] | None = None
    force: StrictBool = False


@router.post("/api/experiments", status_code=status.HTTP_201_CREATED, responses=responses(400, 401, 403, 404, 409, 422, 503), summary="start an experiment")
async def create(body: ExperimentCreate, manager: Manager, who: Operator) -> dict[str, Any]:
    exp = await manager.start(body.model_dump(), who.role)
    return exp.summary()


@router.get("/api/experiments", responses=responses(401), summary="experiments of this server run, newest first")
def list_experiments(manager: Manager, _: Viewer) -> list[dict[str, Any]]:
    return [e.summary() for e in reversed(manager.experiments.values())]


@router.get("/api/experiments/{experiment_id}", responses=responses(401, 404), summary="one experiment, with loop timing and events")
def get_experiment(_: Viewer, exp: ExperimentDep) -> dict[str, Any]:
    return {**exp.summary(), "loop": exp.loop_stats() if exp.running else None, "events": exp.events[-50:]}


@router.post("/api/experiments/{experiment_id}/stop", responses=responses(401, 403, 404, 409, 503), summary="stop (zero torque, reason 'stopped')")
async def stop(_: Operator, exp: ExperimentDep, manager: Manager) -> dict[str, Any]:
    await manager.stop(exp, "stopped", "stopped by the operator")
    return exp.summary()


@router.put("/api/experiments/{experiment_id}/setpoint", responses=responses(400, 401, 403, 404, 409, 422, 503), summary="new setpoint (step or smooth move)")
async def setpoint(_: Operator, body: SetpointIn, exp: ExperimentDep, manager: Manager) -> dict[str, Any]:
    return {"setpoint": await manager.set_setpoint(exp, body.model_dump())}


@router.get("/api/experiments/{experiment_id}/gains", responses=responses(401, 404, 409, 503), summary="the running controller's gains")
def get_gains(_: Viewer, exp: ExperimentDep, manager: Manager) -> dict[str, Any]:
    return {"controller": exp.controller_name, "gains": manager.gains(exp)}


@router.put("/api/experiments/{experiment_id}/gains", responses=responses(400, 401, 403, 404, 409, 422, 503), summary="replace the gains (or redesign from weights)")
async def put_gains(_: Operator, body: GainsIn, exp: ExperimentDep, manager: Manager) -> dict[str, Any]:
    gains = await manager.set_gains(exp, body.gains, body.weights, body.force)
    return {"controller": exp.controller_name, "gains": gains}
