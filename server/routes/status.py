"""``GET /api/health`` (no token) and ``GET /api/status`` (viewer)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from armlab import __version__
from server.auth import Viewer
from server.routes.deps import Manager, responses

router = APIRouter(tags=["status"])


@router.get("/api/health", summary="liveness (no token needed)")
async def health() -> dict[str, Any]:
    # async: answered on the event loop without a worker-thread hop, so it measures the loop itself
    return {"status": "ok", "version": __version__}


@router.get("/api/status", responses=responses(401, 422), summary="E-stop, running experiments and their loop timing")
def status(manager: Manager, request: Request, who: Viewer,
           lag_window_s: Annotated[float | None, Query(gt=0, le=3600, allow_inf_nan=False,
                                                       description="web.loop_lag_* over the last this many s "
                                                                   "(default and at most settings.lag_window_s)")]
           = None) -> dict[str, Any]:
    """Per running experiment, ``loop`` holds ``rate_hz`` (measured over the last
    ≤ 5 s), ``period_error_p99_us`` (|actual − nominal period|), ``overruns``
    (cycles whose work ended after the next deadline), ``cycles``,
    ``stale_cycles`` (no fresh driver data), the scheduling ``policy`` granted
    and a ``warning`` when it is not real-time. ``store`` is the session
    store's ``ok``, ``backend``, ``reason`` (why not ok), ``since`` and
    ``spooled_chunks`` (recorded, not yet in the store); null without a store. ``role`` is the caller's
    (``operator`` or ``viewer``): the dashboard disables what a viewer may not do.

    ``recording`` (per experiment, when it is recorded) counts the samples
    taken, written and ``lost`` (each loss is also a gap in the session), and
    how far its thread is ``behind_samples`` the loop.

    ``web`` is the web process's own health: ``loop_lag_p99_ms`` and
    ``loop_lag_max_ms``, how late its event loop ran a repeating 10 ms timer
    over the last ``loop_lag_window_s`` (server.lag). ``estop_endpoint`` is
    the dedicated E-stop (``POST http://<this host>:<port><path>`` with the
    operator token; its own process: it does not wait for the event loop; ``alive``
    false, and a warning, if that process has ended)."""
    exps = []
    warnings: list[str] = []
    for e in manager.running():
        loop = e.loop_stats()
        for w in [loop.get("warning")] + [f"experiment {e.id}: {w}" for w in e.warnings]:
            if w and w not in warnings:
                warnings.append(w)
        rec = next((c.view() for c in list(e.consumers) if type(c).__name__ == "SessionRecording"), None)
        ring = e.ring
        for d in list(e.drains):
            if type(d.consumer).__name__ == "SessionRecording" and rec is not None and ring is not None:
                rec["behind_samples"] = max(0, ring.write_seq - d.reader.seq) if ring.ints is not None else None
        if rec is not None and rec["lost"]:
            msg = f"experiment {e.id}: the recording lost {rec['lost']} samples ({rec['gaps']} gap(s) in the session)"
            if msg not in warnings:
                warnings.append(msg)
        exps.append({"id": e.id, "rig": e.rig_name, "kind": e.kind, "driver": e.driver,
                     "controller": e.controller_name, "state": e.state, "session_id": e.session_id,
                     "setpoint": e.setpoint, "loop": loop, "recording": rec})
    lag = getattr(request.app.state, "lag", None)
    web = lag.stats(lag_window_s) if lag is not None else {"loop_lag_p99_ms": None, "loop_lag_max_ms": None}
    es = getattr(request.app.state, "estop_server", None)
    endpoint = es.info() if es is not None else None
    if endpoint is not None and not endpoint["alive"]:
        warnings.append("the dedicated E-stop endpoint's process has ended: the dashboard falls back to "
                        "POST /api/estop; restart the server")
    return {"version": __version__, "role": who.role, "estop": manager.estop, "experiments": exps, "warnings": warnings,
            "max_experiments": manager.settings.loop.max_experiments, "web": web,
            "estop_endpoint": endpoint, "store": _store(request)}


def _store(request: Request) -> dict[str, Any] | None:
    store = getattr(request.app.state, "store", None)
    return store.health() if store is not None else None
