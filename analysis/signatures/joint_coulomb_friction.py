"""SCARA Coulomb friction: each joint's torque residual steps with the sign of its rate."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, correlation, fmt

UNITS = ("N m", "N m", "N")


def evidence(ctx) -> dict:
    w = ctx.windows
    r, v = w["tau_res"], w["qd"]
    moving = np.abs(v) > 1e-3
    corr = [correlation(r[moving[:, j], j], -np.sign(v[moving[:, j], j])) if moving[:, j].sum() > 10 else 0.0
            for j in range(3)]
    return {"corr": corr}


def explain(fit: dict, ev: dict, ctx) -> str:
    T = fit["params"]["torques"]
    s = fit["sigma"].get("torques") or [None] * 3
    parts = ", ".join(f"joint {j + 1}: {fmt(T[j], s[j], UNITS[j])}" for j in range(3))
    corr = ", ".join(f"{c:.2f}" for c in ev["corr"])
    return (f"Each joint's torque residual jumps when its rate changes sign (correlation with −sign q̇: {corr}): "
            f"a constant friction torque opposing the motion, with stiction at rest. Fitted Coulomb torques "
            f"{parts}. " + before_after(fit))


SIGNATURE = Signature(
    id="joint_coulomb_friction", kinds=("scara",), vector=("torques",),
    to_params=lambda v, ctx: {"torques": [float(x) for x in v]},
    probe=lambda ctx: np.array([1.0, 0.5, 2.0]),
    bounds=lambda ctx: (np.zeros(3), np.full(3, 0.5 * min(ctx.rig.limits.tau1, ctx.rig.limits.tau2, ctx.rig.limits.f3))),
    evidence=evidence, explain=explain,
)
