"""``/ws/telemetry?experiment=ID``: live ticks as JSON (format: :mod:`server.stream`);
``/ws/telemetry?session=ID``: a recorded session replayed in the same format
(:func:`sessions.replay.serve_replay`: ``speed`` 0.25–8, and the client may send
``{"speed": 2}``, ``{"pause": true}``, ``{"seek": 12.5}``).

Query parameters: ``experiment`` or ``session``, ``decimate`` (every N-th cycle,
1 = full rate), ``channels`` (comma-separated subset, default all). The token comes in the
``armlab_token`` cookie (the dashboard's way), an ``Authorization: Bearer``
header, or (deprecated, redacted in the log) a ``token`` query parameter:
:func:`server.auth.websocket_principal`. A missing or wrong token refuses the
handshake (HTTP 403); an unknown experiment or bad parameter is reported in an
``{"type": "error"}`` message and the socket is closed (code 4404 / 4422).
"""

from __future__ import annotations

import json
import math

from fastapi import APIRouter, WebSocket

from drivers import telemetry as tm
from server.auth import websocket_principal
from server.stream import serve_client

router = APIRouter(tags=["telemetry"])


@router.websocket("/ws/telemetry")
async def telemetry_ws(ws: WebSocket) -> None:
    if websocket_principal(ws) is None:
        await ws.close(code=1008, reason="missing or invalid token")
        return
    await ws.accept()
    q = ws.query_params
    if "session" in q and "experiment" not in q:
        await _replay(ws, q)
        return
    manager = ws.app.state.manager
    exp = manager.experiments.get(q.get("experiment", ""))
    if exp is None or getattr(exp, "hub", None) is None:
        await _refuse(ws, 4404, f"experiment = {q.get('experiment')!r}: no such experiment")
        return
    try:
        decimate = int(q.get("decimate", "1"))
        if not 1 <= decimate <= 10000:
            raise ValueError
    except ValueError:
        await _refuse(ws, 4422, f"decimate = {q.get('decimate')!r}: must be an integer in [1, 10000]")
        return
    names = tm.names(exp.kind)
    if q.get("channels"):
        chosen = [c.strip() for c in q["channels"].split(",") if c.strip()]
        unknown = [c for c in chosen if c not in names]
        if unknown or not chosen:
            await _refuse(ws, 4422, f"channels = {q['channels']!r}: unknown {unknown}; known: {', '.join(names)}")
            return
        channels = tuple(dict.fromkeys(["t", "cycle"] + chosen))
    else:
        channels = tuple(names)
    await serve_client(ws, exp.hub, decimate, channels)


async def _replay(ws: WebSocket, q) -> None:
    store = ws.app.state.store
    if store is None:
        await _refuse(ws, 4404, "replay needs the session store (the sessions package is not installed)")
        return
    from sessions.replay import serve_replay
    from sessions.store import SessionNotFound

    try:
        speed = float(q.get("speed", "1"))
        decimate = int(q.get("decimate", "1"))
        if not math.isfinite(speed):
            raise ValueError
    except ValueError:
        await _refuse(ws, 4422, f"speed = {q.get('speed')!r}, decimate = {q.get('decimate')!r}: must be numbers")
        return
    channels = [c.strip() for c in q["channels"].split(",") if c.strip()] if q.get("channels") else None
    try:
        await serve_replay(ws, store, q["session"], speed=speed, decimate=decimate, channels=channels)
    except SessionNotFound:
        await _refuse(ws, 4404, f"session = {q['session']!r}: no such session")
    except ValueError as exc:
        await _refuse(ws, 4422, str(exc))


async def _refuse(ws: WebSocket, code: int, detail: str) -> None:
    await ws.send_text(json.dumps({"type": "error", "detail": detail}))
    await ws.close(code)
