"""``POST /api/estop`` and ``POST /api/estop/reset`` (operator).

The E-stop stops every running experiment (reason ``estop``: zero torque at
the next cycle) and latches: no experiment starts and no setpoint or gains
change is accepted until it is reset.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.auth import Operator
from server.routes.deps import Manager, responses

router = APIRouter(tags=["estop"])


@router.post("/api/estop", responses=responses(401, 403, 503), summary="stop everything and latch")
async def estop(manager: Manager, who: Operator) -> dict[str, Any]:
    return await manager.trigger_estop(who.role)


@router.post("/api/estop/reset", responses=responses(401, 403, 409), summary="release the latch (running nothing)")
def estop_reset(manager: Manager, _: Operator) -> dict[str, Any]:
    return manager.reset_estop()
