"""Dependencies and field types shared by the routers."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from pydantic import AllowInfNan, BaseModel, Strict

from server.auth import Principal, require_viewer
from server.experiments import Experiment, ExperimentManager

#: A JSON number, finite: ``true`` and ``"0.3"`` are refused (pydantic's lax mode would read them
#: as 1.0 and 0.3), so are NaN and ±Infinity (Python's JSON reader accepts those literals) and
#: numbers beyond the float range (``1e400`` reads as inf). Integers are accepted as floats.
Num = Annotated[float, Strict(), AllowInfNan(False)]


def get_manager(request: Request) -> ExperimentManager:
    return request.app.state.manager


Manager = Annotated[ExperimentManager, Depends(get_manager)]


def get_experiment(experiment_id: str, manager: Manager,
                   _: Annotated[Principal, Depends(require_viewer)]) -> Experiment:
    """The experiment of the path, after the token: without one, 401 for every id (no probing ids)."""
    return manager.get(experiment_id)


ExperimentDep = Annotated[Experiment, Depends(get_experiment)]


class ErrorOut(BaseModel):
    """Every refusal: ``detail`` is a sentence, or FastAPI's list of errors (``loc``, ``msg``, ``input``)."""

    detail: str | list[dict[str, Any]]


ERRORS = {
    400: "the body is not JSON (or not multipart form data) at all",
    401: "missing or invalid token (asked before anything is looked up)",
    403: "the viewer token on a route that needs the operator's",
    404: "no such experiment, session, job, rig or version",
    409: "conflict: the E-stop is latched, the experiment is not running, or a limit is reached",
    413: "the upload is larger than the limit",
    422: "invalid input: each error names the field, the value and the rule",
    429: "too many analyses queued: try again after Retry-After seconds",
    503: "a device, the loop process, the 3D view or the session store is unavailable",
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: the error codes it can answer, documented in its OpenAPI."""
    return {c: {"model": ErrorOut, "description": ERRORS[c]} for c in codes}
