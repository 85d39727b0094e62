"""Dependencies and field types shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from pydantic import AllowInfNan, Strict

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
