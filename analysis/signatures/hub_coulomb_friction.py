"""Coulomb friction at the hub: the torque residual steps with the sign of θ̇."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, correlation, fmt


def evidence(ctx) -> dict:
    w = ctx.windows
    moving = np.abs(w["omega"]) > 0.05
    if moving.sum() < 4:
        return {"corr": 0.0, "step": 0.0, "windows": int(moving.sum())}
    d, s = w["d"][moving], np.sign(w["omega"][moving])
    fwd, bwd = d[s > 0], d[s < 0]
    step = (fwd.mean() if fwd.size else 0.0) - (bwd.mean() if bwd.size else 0.0)
    return {"corr": correlation(d, -s), "step": float(step), "windows": int(moving.sum())}


def explain(fit: dict, ev: dict, ctx) -> str:
    T, sT = fit["params"]["torque"], fit["sigma"].get("torque")
    return (f"The torque residual steps with the sign of θ̇: the arm moves as if about {abs(ev['step']) / 2:.3g} N m "
            f"of the drive torque were lost against the direction of motion, forward and backward alike "
            f"(correlation with −sign θ̇: {ev['corr']:.2f} over {ev['windows']} windows). That is Coulomb friction "
            f"at the hub, a constant torque opposing the "
            f"motion that sticks the hub when the drive torque is below it. Fitted T_c = {fmt(T, sT, 'N m')}. "
            + before_after(fit))


SIGNATURE = Signature(
    id="hub_coulomb_friction", kinds=("flexible_arm",), vector=("torque",),
    to_params=lambda v, ctx: {"torque": float(v[0])},
    probe=lambda ctx: np.array([0.01 * ctx.rig.motor.peak_torque]),
    bounds=lambda ctx: (np.array([0.0]), np.array([0.5 * ctx.rig.motor.peak_torque])),
    evidence=evidence, explain=explain,
)
