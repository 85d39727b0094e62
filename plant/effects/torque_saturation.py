"""The delivered torque is clipped below the rig's peak torque."""

from __future__ import annotations

from dataclasses import replace

from numba import njit

from plant.effects.base import EffectDef, ParamDef


@njit(cache=True, _nrt=False)
def clip_torque(u: float, limit: float) -> float:
    """u clipped to [−limit, limit], N m."""
    if u > limit:
        return limit
    if u < -limit:
        return -limit
    return u


EFFECT = EffectDef(
    id="torque_saturation",
    kinds=("flexible_arm",),
    params=(ParamDef("limit", "N m", lambda rig: (1e-3, rig.motor.peak_torque)),),
    apply=lambda truth, p, rig: replace(truth, torque_limit=p["limit"]),
    physics="delivered torque clipped below the rig's peak_torque",
)
