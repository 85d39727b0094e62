"""The delivered torque follows the command through a first-order lag.

T_a τ̇_d = u − τ_d. Linear: the kernel adds τ_d as a state of the exactly
integrated linear part (``lag_rows``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from plant.effects.base import EffectDef, ParamDef


def lag_rows(A: np.ndarray, i_tau: int, i_u: int, time_constant: float) -> None:
    """Write τ̇_d = (u − τ_d)/T_a into row ``i_tau`` of the augmented matrix A (in place)."""
    A[i_tau, i_tau] = -1.0 / time_constant
    A[i_tau, i_u] = 1.0 / time_constant


EFFECT = EffectDef(
    id="amplifier_lag",
    kinds=("flexible_arm",),
    params=(ParamDef("time_constant", "s", lambda rig: (0.0, 0.1)),),
    apply=lambda truth, p, rig: replace(truth, amp_time_constant=p["time_constant"]),
    physics="delivered torque follows the command through a first-order lag",
)
