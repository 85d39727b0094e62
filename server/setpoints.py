"""Setpoints: planned in the web process with ``controllers.trajectories``, run in the loop.

A request body (``PUT /api/experiments/{id}/setpoint``) is validated and
planned here, where a refusal is a 422 and planning time (inverse kinematics,
the torque check of a whole move) costs the loop nothing. The plan is a
``trajectories.Schedule`` on the loop's clock (``t`` of the ticks): it starts
``LEAD`` seconds after the newest tick, from the reference the previous
schedule gives at that instant, so consecutive setpoints join without a jump
even mid-move. The loop samples it through :class:`ScheduleReference` and
hands the controllers the full reference [r, ṙ, r̈] (their feed-forward).

Body: arm ``{"theta"}``; SCARA ``{"theta1", "theta2", "d3"}`` or ``{"x", "y",
"z"}`` (a straight line in space); optional ``duration`` (s): 0 is a step,
omitted the quickest quintic move within the torque budget, longer ones are
kept (or stretched when they would exceed it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from plant.errors import InputError
from plant.rig import Rig

#: s between the newest tick and the start of a new schedule (> the command's way to the loop)
LEAD = 0.02


class SetpointError(InputError):
    """A request whose shape is wrong: ``field``, ``value`` and ``rule`` for the 422."""

    def __init__(self, field: str, value: Any, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {value!r}: {rule}")


class ScheduleReference:
    """Loop side of a schedule: ``sample(t, out)`` fills [r, ṙ, r̈] (3n,) without allocating."""

    def __init__(self, schedule: Any):
        self.schedule = schedule
        self.n = int(schedule.n)

    def begin(self, t: float, current: np.ndarray) -> None:
        """Nothing to bind: the schedule was planned from the reference in force at its t0."""

    def sample(self, t: float, out: np.ndarray) -> None:
        self.schedule.sample_full(t, out)

    def __repr__(self) -> str:
        return f"ScheduleReference({self.schedule!r})"


def setpoint_limits(rig: Rig) -> dict[str, list[float]]:
    """The limits a setpoint must respect, for ``GET /api/rigs`` (rad, m, s)."""
    from controllers import trajectories as tr

    if rig.kind == "flexible_arm":
        lims = {"theta": list(tr.arm_theta_limits(rig))}
    else:
        lims = {k: list(v) for k, v in tr.scara_joint_limits(rig).items()}
    lims["duration"] = [0.0, float(tr.MAX_DURATION)]
    return lims


def plan(rig: Rig, body: dict[str, Any], start: np.ndarray, t0: float) -> tuple[Any, dict[str, Any]]:
    """Validate a setpoint body and plan it from ``start`` (n,) at loop time ``t0``.

    Returns (schedule, payload for the event log and the response). Raises
    InputError (``SetpointError`` or the planner's, naming field, value and rule).
    """
    from controllers import trajectories as tr

    given = {k: v for k, v in body.items() if v is not None}
    duration = given.pop("duration", None)
    keys = set(given)
    if rig.kind == "flexible_arm":
        if keys != {"theta"}:
            bad = sorted(keys - {"theta"})
            raise SetpointError(bad[0] if bad else "theta", given.get(bad[0]) if bad else None,
                                'a flexible-arm setpoint is {"theta": rad} with an optional duration (s)')
        sched = tr.plan_move(rig, start, theta=given["theta"], t0=t0, duration=duration)
        payload: dict[str, Any] = {"theta": float(given["theta"])}
    elif keys == {"theta1", "theta2", "d3"}:
        joints = [given["theta1"], given["theta2"], given["d3"]]
        sched = tr.plan_move(rig, start, joints=joints, t0=t0, duration=duration)
        payload = {"theta1": float(joints[0]), "theta2": float(joints[1]), "d3": float(joints[2])}
    elif keys == {"x", "y", "z"}:
        xyz = [given["x"], given["y"], given["z"]]
        sched = tr.plan_move(rig, start, xyz=xyz, t0=t0, duration=duration)
        q = sched.sample(sched.t_end)
        payload = {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2]),
                   "theta1": float(q[0]), "theta2": float(q[1]), "d3": float(q[2])}
    else:
        bad = sorted(keys - {"theta1", "theta2", "d3", "x", "y", "z"}) or sorted(keys)
        raise SetpointError(bad[0] if bad else "theta1", given.get(bad[0]) if bad else None,
                            "a SCARA setpoint is {theta1, theta2, d3} (rad, rad, m) or {x, y, z} (m), "
                            "with an optional duration (s)")
    payload.update(duration=float(sched.duration), t0=float(t0), stretched=bool(getattr(sched, "stretched", False)))
    return sched, payload
