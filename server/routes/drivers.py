"""``/api/drivers``: installed drivers (entry-point group ``armlab.drivers``), and the fault reset.

``POST /api/drivers/{name}/fault-reset`` (operator) clears a device fault with
no experiment running on that rig or bus: a driver that offers
``reset_faults(node)`` (the ``canopen`` driver: a rising edge of CiA 402
controlword bit 7, ``docs/canopen.md``) is opened for it and closed again.
The answer says what each drive's fault was (0x603F in words) and the state it
is in now; a fault that does not clear is a 409 naming it.
"""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict, Field

from drivers.base import DriverError
from drivers.registry import check_driver, driver_class, driver_names, make_driver
from server.auth import Operator, Viewer
from server.experiments import Conflict, DeviceError
from server.routes.deps import Manager, responses

router = APIRouter(tags=["drivers"])


@router.get("/api/drivers", responses=responses(401), summary="installed drivers and the JSON schema of their options")
def drivers(_: Viewer) -> list[dict[str, Any]]:
    out = []
    for name in driver_names():
        try:
            cls = driver_class(name)
        except Exception as exc:   # a broken third-party plugin must not hide the others
            out.append({"name": name, "summary": "", "error": f"{type(exc).__name__}: {exc}"})
            continue
        out.append({"name": name, "summary": cls.summary, "options_schema": cls.Options.model_json_schema(),
                    "fault_reset": hasattr(cls, "reset_faults")})
    return out


class FaultResetIn(BaseModel):
    """The rig and the driver options of the bus to reset on (as for ``POST /api/experiments``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"rig": "flexarm-default", "driver_options": {"interface": "socketcan", "channel": "can0"}}]})

    rig: str = Field(..., min_length=1, max_length=200, description="a name from GET /api/rigs")
    driver_options: dict[str, Any] = Field(default_factory=dict, description="validated by the driver's schema")
    node: str | None = Field(None, min_length=1, max_length=100,
                             description="one amplifier of the mapping (omitted: every amplifier)")


def _bus(options: dict[str, Any]) -> tuple | None:
    """What identifies a CAN bus in a driver's options (None: an emulator of its own)."""
    if options.get("emulator") is not None:
        return None
    return options.get("interface"), options.get("channel")


@router.post("/api/drivers/{name}/fault-reset", responses=responses(400, 401, 403, 404, 409, 422, 503),
             summary="clear a device fault (no experiment running on that rig or bus)")
async def fault_reset(name: str, body: FaultResetIn, manager: Manager, who: Operator) -> dict[str, Any]:
    if name not in driver_names():
        raise HTTPException(404, f"no driver {name!r}; installed: {', '.join(driver_names())}")
    cls = driver_class(name)
    if not hasattr(cls, "reset_faults"):
        raise Conflict(f"driver {name!r} has no fault reset; drivers with one: "
                       f"{', '.join(n for n in driver_names() if hasattr(driver_class(n), 'reset_faults')) or '(none)'}")
    rig, _ = await asyncio.to_thread(manager.rig, body.rig)
    opts = await asyncio.to_thread(check_driver, name, rig, body.driver_options)
    options = opts.model_dump(mode="json")
    bus = _bus(options)
    for e in manager.running():
        if e.rig_name == body.rig or (e.driver == name and bus is not None and _bus(e.driver_options) == bus):
            raise Conflict(f"experiment {e.id} is running on rig {e.rig_name!r} ({e.driver}, "
                           f"{e.driver_options.get('channel')!r}): stop it before a fault reset")
    if body.rig in manager.resetting:
        raise Conflict(f"a fault reset of rig {body.rig!r} is under way")
    manager.resetting.add(body.rig)
    try:
        result = await asyncio.to_thread(_reset, name, body.rig, rig, opts, body.node)
    finally:
        manager.resetting.discard(body.rig)
    stuck = [r for r in result if not r["cleared"]]
    if stuck:
        raise Conflict("; ".join(f"amplifier {r['node']!r} is still {r['now']!r} after the fault reset: error code "
                                 f"0x603F = {r['fault_hex']} ({r['fault']}); remove the cause and reset again"
                                 for r in stuck))
    return {"rig": body.rig, "driver": name, "by": who.role, "amplifiers": result,
            "faults_cleared": [r["node"] for r in result if r["was"] != r["now"]]}


def _reset(name: str, rig_name: str, rig: Any, opts: Any, node: str | None) -> list[dict[str, Any]]:
    drv = make_driver(name, rig, opts)
    try:
        return drv.reset_faults(node)
    except DriverError as exc:
        raise DeviceError(f"fault reset on rig {rig_name!r}: {exc}") from exc
