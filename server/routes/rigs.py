"""``GET /api/rigs``: the rigs an experiment can run on, with their limits and controllers."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from drivers import telemetry
from drivers.base import command_limits
from plant.rig import dumps_rig
from server.auth import Viewer
from server.routes.deps import Manager, responses
from server.setpoints import setpoint_limits

router = APIRouter(tags=["rigs"])


@router.get("/api/rigs", responses=responses(401), summary="rigs, their channels, limits and controllers")
def rigs(manager: Manager, _: Viewer) -> list[dict[str, Any]]:
    out = []
    for name, (rig, source) in sorted(manager.rigs.items()):
        out.append({
            "name": name, "kind": rig.kind, "source": source, "rate_hz": rig.sampling.rate,
            "inputs": list(rig.input_channels),
            "command_limits": dict(zip(rig.input_channels, command_limits(rig).tolist())),
            "setpoint_limits": setpoint_limits(rig),
            "channels": [{"name": c.name, "unit": c.unit, "doc": c.doc} for c in telemetry.channels(rig.kind)],
            "controllers": manager.controller_names(rig.kind),
            "toml": dumps_rig(rig),
        })
    return out
