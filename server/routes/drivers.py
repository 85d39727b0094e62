"""``GET /api/drivers``: installed drivers (entry-point group ``armlab.drivers``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from drivers.registry import driver_class, driver_names
from server.auth import Viewer
from server.routes.deps import responses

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
        out.append({"name": name, "summary": cls.summary, "options_schema": cls.Options.model_json_schema()})
    return out
