"""User effects in the dashboard (spec §3.2): the editor's live check.

``POST /api/effects/check`` (viewer) reads one effect as the editor holds it —
name, physics, ``enters``, expression, parameters with bounds — through the
very parser of effect files (``plant.effects.user.user_effect``, no ``eval``),
then compiles it for the rig of the session (or the named rig), which refuses
what parses but cannot run there (``q7`` on a four-mode model, ``eps4`` with
three gauges). A refusal is an answer, not an error: ``valid: false`` and the
error naming the field, the offending token and its column, so the editor can
mark the field while the user types. A valid effect comes back as the effect
file text (``toml``) that ``POST /api/sessions/{id}/analysis`` fits and
``POST /api/rig-versions/{name}`` (``effects``) stores.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from plant.effects.user import EffectError, check_on_rig, dumps_effects, symbols_of, user_effect
from plant.errors import InputError
from plant.rig import loads_rig
from server.auth import Viewer
from server.routes.deps import Manager, responses

router = APIRouter(tags=["analysis"])


class EffectDraft(BaseModel):
    """One user effect as the editor holds it; values are checked by the effect-file parser, not here,
    so that a refusal names the editor's field."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "session": "3f2a…", "name": "aero_drag", "physics": "air drag on the beam", "enters": "hub_torque",
        "expression": "-c * theta_dot * abs(theta_dot)", "params": {"c": 0.001}, "bounds": {"c": [0.0, 1.0]}}]})

    session: str | None = Field(None, max_length=64, description="check against the rig this session ran with")
    rig: str | None = Field(None, max_length=200, description="…or against a rig the server knows")
    name: str = Field(..., max_length=64)
    physics: str = Field("", max_length=500)
    enters: str = Field(..., max_length=64)
    expression: str = Field(..., max_length=2000)
    params: dict[str, Any] = Field(default_factory=dict, max_length=16)
    bounds: dict[str, Any] = Field(default_factory=dict, max_length=16)


def _rig_of(body: EffectDraft, request: Request, manager):
    if body.session:
        from sessions.store import SessionNotFound

        store = getattr(request.app.state, "store", None)
        if store is None:
            raise HTTPException(503, "the session store is not open")
        try:
            info = store.get_session(body.session)
        except SessionNotFound as exc:
            raise HTTPException(404, str(exc)) from None
        return loads_rig(info["rig_toml"], source=f"session {body.session[:8]}")
    if body.rig:
        return manager.rig(body.rig)[0]
    raise InputError("session or rig: name the session (or the rig) the effect is written for")


@router.post("/api/effects/check", responses=responses(400, 401, 404, 422, 503),
             summary="check a user effect (spec §3.2) as the editor holds it: valid, or the field and token at fault")
def check_effect(body: EffectDraft, request: Request, manager: Manager, _: Viewer) -> dict[str, Any]:
    rig = _rig_of(body, request, manager)
    table = {"physics": body.physics, "enters": body.enters, "expression": body.expression,
             "params": body.params, "bounds": body.bounds}
    try:
        ue = user_effect(body.name, table, rig.kind)
        check_on_rig(ue, rig)
    except EffectError as exc:
        return {"valid": False, "errors": [exc.to_json()]}
    except InputError as exc:  # pragma: no cover - every refusal of the parser is an EffectError
        return {"valid": False, "errors": [{"field": None, "message": str(exc), "token": None, "column": None}]}
    return {"valid": True, "id": ue.id, "rig": rig.name, "kind": rig.kind, "toml": dumps_effects([ue]),
            "symbols": sorted(symbols_of(ue.tree)), "params": list(ue.params)}
