"""Dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.experiments import Experiment, ExperimentManager


def get_manager(request: Request) -> ExperimentManager:
    return request.app.state.manager


Manager = Annotated[ExperimentManager, Depends(get_manager)]


def get_experiment(experiment_id: str, manager: Manager) -> Experiment:
    return manager.get(experiment_id)


ExperimentDep = Annotated[Experiment, Depends(get_experiment)]
