"""``GET /api/health`` (no token) and ``GET /api/status`` (viewer)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from armlab import __version__
from server.auth import Viewer
from server.routes.deps import Manager

router = APIRouter(tags=["status"])


@router.get("/api/health", summary="liveness (no token needed)")
def health() -> dict[str, Any]:
    return {"status": "ok", "version": __version__}


@router.get("/api/status", summary="E-stop, running experiments and their loop timing")
def status(manager: Manager, who: Viewer) -> dict[str, Any]:
    """Per running experiment, ``loop`` holds ``rate_hz`` (measured over the last
    ≤ 5 s), ``period_error_p99_us`` (|actual − nominal period|), ``overruns``
    (cycles whose work ended after the next deadline), ``cycles``,
    ``stale_cycles`` (no fresh driver data), the scheduling ``policy`` granted
    and a ``warning`` when it is not real-time. ``role`` is the caller's
    (``operator`` or ``viewer``): the dashboard disables what a viewer may not do."""
    exps = []
    warnings: list[str] = []
    for e in manager.running():
        loop = e.loop_stats()
        for w in [loop.get("warning")] + [f"experiment {e.id}: {w}" for w in e.warnings]:
            if w and w not in warnings:
                warnings.append(w)
        exps.append({"id": e.id, "rig": e.rig_name, "kind": e.kind, "driver": e.driver,
                     "controller": e.controller_name, "state": e.state, "session_id": e.session_id,
                     "setpoint": e.setpoint, "loop": loop})
    return {"version": __version__, "role": who.role, "estop": manager.estop, "experiments": exps, "warnings": warnings,
            "max_experiments": manager.settings.loop.max_experiments}
