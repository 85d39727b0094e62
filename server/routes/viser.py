"""The 3D view through the lab server: viser's bundled page at ``/viser/``, a token-checking
WebSocket relay to viser's loopback port, ``/ws/view3d`` (the shared view's controls) and
``/api/view3d`` (scene state, arm geometry).

viser has no authentication of its own, so it listens on loopback only
(:mod:`server.view3d`) and browsers reach it here: ``GET /viser/`` serves the
client page that ships inside the ``viser`` package; its WebSocket
(``/viser``: the page's own URL, where the viser client connects by default) is
accepted only with a valid token (``?token=`` or the ``armlab_token`` cookie from a
page of this server, as ``/ws/telemetry``) and relayed message by message to
``ws://127.0.0.1:<viser port>``.

The shared view's controls (any token: they change what the 3D view shows, never a rig) go
over ``/ws/view3d?token=…``, so that a replay's hold on the view ends with its page:

* send ``{"exaggeration": 10}`` (1–200): the beam's deflection drawn × this
* send ``{"follow": {"session", "position", "speed", "paused"}}``: draw that session at its
  position (the replay page sends it on every pause, seek and speed change, and once a second);
  the 3D view moves on at ``speed`` in between and returns to the live rigs when the socket closes
  or after ``{"unfollow": true}``
* receive ``{"type": "state", "exaggeration", "sources", "follow"}`` on connect, after each
  command and every 2 s; ``{"type": "error", "field", "msg"}`` for a bad command (nothing changes)

Reads (any token):

* ``GET /api/view3d`` — the scene as viser holds it (:meth:`View3D.snapshot`)
* ``GET /api/view3d/geometry?session=ID`` or ``?rig=NAME`` — the arm's gauge positions and the
  tip-deflection gain u(L) ≈ gᵀε (``plant.flexarm.strain.tip_from_strain_gain``), for the
  session comparison's residual vibration
"""

from __future__ import annotations

import asyncio
import logging
from functools import lru_cache
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse
from pydantic import BaseModel, ConfigDict, Field, StrictBool

from server.auth import Viewer, websocket_principal
from server.routes.deps import Num, responses

log = logging.getLogger(__name__)
router = APIRouter(tags=["view3d"])


# Injected first into viser's page: ``?maxFps=N`` caps the client's animation frames. Without a GPU,
# Chromium reads every WebGL frame back on the embedding page's main thread (same origin: the same
# thread), and viser's client draws at the display rate for 250 ms after each update, so a scene
# moving at 30 Hz is read back 60 times a second; the dashboard asks for fewer frames when it finds
# software WebGL (docs/dashboard.md, "Benchmark"). The callbacks of one capped frame run together,
# with the host frame's timestamp, as requestAnimationFrame's do.
_FPS_CAP = b"""<script>(function () {
  var fps = Number(new URLSearchParams(location.search).get('maxFps'));
  if (!(fps > 0 && fps < 240)) return;
  var raf = window.requestAnimationFrame.bind(window), period = 1000 / fps;
  var pending = new Map(), nextId = 1, armed = false, due = -1e9;
  function pump(t) {
    if (t < due - 2) { setTimeout(function () { raf(pump); }, Math.max(0, due - t - 8)); return; }
    // the schedule advances by whole periods, so a slow display (a host frame landing past the due time)
    // does not also slow the cap: the average stays at fps as long as the display draws faster than that
    due = (t - due > period) ? t + period : due + period;
    armed = false;
    var cbs = Array.from(pending.values()); pending.clear();
    for (var i = 0; i < cbs.length; i++) { try { cbs[i](t); } catch (e) { setTimeout(function () { throw e; }); } }
  }
  window.requestAnimationFrame = function (cb) {
    var id = nextId++; pending.set(id, cb);
    if (!armed) { armed = true; raf(pump); }
    return id;
  };
  window.cancelAnimationFrame = function (id) { pending.delete(id); };
  window.__armlabMaxFps = fps;
})();</script>"""


@lru_cache(maxsize=1)
def _viser_page() -> bytes:
    import viser

    page = (Path(viser.__file__).resolve().parent / "client" / "build" / "index.html").read_bytes()
    head = page.find(b"<head>")
    if head < 0:
        return page
    at = head + len(b"<head>")
    return page[:at] + _FPS_CAP + page[at:]


def _view(request: Request | WebSocket) -> Any:
    view = getattr(request.app.state, "view3d", None)
    if view is None or view.port is None:
        raise HTTPException(503, "the 3D view is not running (viser failed to start: see the server log)")
    return view


@router.get("/viser", include_in_schema=False)
def viser_redirect(request: Request) -> RedirectResponse:
    q = request.url.query
    return RedirectResponse("/viser/" + (f"?{q}" if q else ""), status_code=307)


@router.get("/viser/", responses=responses(503), summary="the 3D view's page (viser's bundled client)", response_class=HTMLResponse)
def viser_page(request: Request) -> Response:
    _view(request)
    return Response(_viser_page(), media_type="text/html; charset=utf-8",
                    headers={"Cache-Control": "no-cache", "X-Frame-Options": "SAMEORIGIN"})


async def _relay(ws: WebSocket) -> None:
    if websocket_principal(ws) is None:
        await ws.close(code=1008, reason="missing or invalid token")
        return
    view = getattr(ws.app.state, "view3d", None)
    if view is None or view.port is None:
        await ws.close(code=1011, reason="the 3D view is not running")
        return
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    proto = next((p for p in offered if p.startswith("viser-v")), None)
    try:
        upstream = await connect(f"ws://127.0.0.1:{view.port}", subprotocols=[proto] if proto else None,
                                 max_size=None, compression=None, open_timeout=5, ping_interval=None)
    except (OSError, asyncio.TimeoutError) as exc:
        await ws.close(code=1011, reason=f"3D view unreachable: {exc}"[:120])
        return
    await ws.accept(subprotocol=proto)

    async def down() -> None:   # viser → browser
        try:
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await ws.send_bytes(msg)
                else:
                    await ws.send_text(msg)
        except ConnectionClosed:
            pass

    async def up() -> None:     # browser → viser
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await upstream.send(data if data is not None else msg.get("text", ""))

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except Exception:   # pragma: no cover - a socket error on either side ends the relay
        pass
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        try:
            await ws.close()
        except RuntimeError:
            pass


@router.websocket("/viser")
async def viser_ws(ws: WebSocket) -> None:
    await _relay(ws)


class OptionsIn(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    exaggeration: Num = Field(..., ge=1, le=200, description="beam deflection drawn × this")


class FollowIn(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    session: str = Field(..., min_length=1, max_length=64)
    position: Num = Field(..., ge=-1e9, le=1e9, description="s, session clock")
    speed: Num = Field(1.0, ge=0.25, le=8)
    paused: StrictBool = False


@router.get("/api/view3d", responses=responses(401, 503), summary="the 3D scene as viser holds it: nodes, poses, sources")
def view3d_state(request: Request, _: Viewer) -> dict[str, Any]:
    return _view(request).snapshot()


@router.websocket("/ws/view3d")
async def view3d_ws(ws: WebSocket) -> None:
    """The shared 3D view's controls (module docstring); a follow ends with its socket."""
    import json

    from pydantic import ValidationError
    from starlette.websockets import WebSocketDisconnect

    if websocket_principal(ws) is None:
        await ws.close(code=1008, reason="missing or invalid token")
        return
    view = getattr(ws.app.state, "view3d", None)
    await ws.accept()
    if view is None or view.port is None:
        await ws.send_text(json.dumps({"type": "error", "field": None, "msg": "the 3D view is not running"}))
        await ws.close(1011)
        return
    owner = object()

    def state() -> str:
        s = view.snapshot(nodes=False)
        return json.dumps({"type": "state", "exaggeration": s["exaggeration"], "sources": s["sources"],
                           "follow": s["follow"], "clients": s["clients"]})

    async def command(msg: dict[str, Any]) -> None:
        if "exaggeration" in msg:
            view.set_exaggeration(OptionsIn(exaggeration=msg["exaggeration"]).exaggeration)
        elif "follow" in msg:
            f = FollowIn.model_validate(msg["follow"])
            if ws.app.state.store is None:
                raise ValueError("no session store: replays cannot be drawn")
            entry = await asyncio.to_thread(view.load_session, ws.app.state.store, f.session)
            view.follow(f.session, entry["kind"], f.position, f.speed, f.paused, owner=owner)
        elif msg.get("unfollow"):
            view.unfollow(owner)
        else:
            raise ValueError(f"unknown command {sorted(msg)}: send exaggeration, follow or unfollow")

    async def ticker() -> None:
        while True:
            await asyncio.sleep(2.0)
            await ws.send_text(state())

    tick = asyncio.create_task(ticker())
    try:
        await ws.send_text(state())
        while True:
            text = await ws.receive_text()
            try:
                msg = json.loads(text)
                if not isinstance(msg, dict):
                    raise ValueError("send a JSON object")
                await command(msg)
            except ValidationError as exc:
                e = exc.errors()[0]
                await ws.send_text(json.dumps({"type": "error", "field": ".".join(str(p) for p in e["loc"]),
                                               "msg": f"{'.'.join(str(p) for p in e['loc'])} = {e.get('input')!r}: "
                                                      f"{e['msg']}"}, default=str))
                continue
            except Exception as exc:   # unknown session, no store, bad JSON: say so, change nothing
                from sessions.store import SessionNotFound

                msg_text = f"no session {exc.args[0]!r}" if isinstance(exc, SessionNotFound) else str(exc)
                await ws.send_text(json.dumps({"type": "error", "field": None, "msg": msg_text or type(exc).__name__}))
                continue
            await ws.send_text(state())
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        tick.cancel()
        view.unfollow(owner)


@router.get("/api/view3d/geometry", responses=responses(401, 404, 422, 503), summary="an arm's gauges and tip-deflection gain (for the comparison)")
async def view3d_geometry(request: Request, _: Viewer, session: str | None = None,
                          rig: str | None = None) -> dict[str, Any]:
    if (session is None) == (rig is None):
        raise HTTPException(422, [{"loc": ["query", "session"], "msg": "give exactly one of session or rig",
                                   "type": "value_error"}])
    if session is not None:
        store = request.app.state.store
        if store is None:
            raise HTTPException(503, "no session store")
        from sessions.store import SessionNotFound

        try:
            info = await asyncio.to_thread(store.get_session, session)
        except SessionNotFound:
            raise HTTPException(404, f"no session {session!r}") from None
        from plant.rig import loads_rig

        the_rig = loads_rig(info["rig_toml"])
    else:
        hit = request.app.state.manager.rigs.get(rig)
        if hit is None:
            raise HTTPException(404, f"no rig {rig!r}")
        the_rig = hit[0]
    return await asyncio.to_thread(_geometry, the_rig)


def _geometry(rig: Any) -> dict[str, Any]:
    if rig.kind != "flexible_arm":
        return {"rig": rig.name, "kind": rig.kind, "link_lengths": [rig.link1.length, rig.link2.length],
                "stroke": rig.link3.stroke}
    from plant.flexarm.model import arm_model
    from plant.flexarm.strain import strain_inverse, tip_from_strain_gain

    m = arm_model(rig)
    return {"rig": rig.name, "kind": rig.kind, "length": m.length, "gauges": list(m.gauge_positions),
            "tip_strain_gain": tip_from_strain_gain(m, strain_inverse(m.C_eps)).tolist(),
            "tip_modal_gain": m.modes.shape(m.length)[:, 0].tolist()}
