"""Viscous friction at the hub: the torque residual is proportional to −θ̇."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, correlation, fmt


def evidence(ctx) -> dict:
    w = ctx.windows
    om, d = w["omega"], w["d"]
    slope = float(-(om @ d) / (om @ om)) if om @ om > 0 else 0.0
    return {"corr": correlation(d, -om), "slope": slope}


def explain(fit: dict, ev: dict, ctx) -> str:
    b, sb = fit["params"]["coefficient"], fit["sigma"].get("coefficient")
    return (f"The torque residual grows in proportion to the hub rate, opposing it (correlation with −θ̇: "
            f"{ev['corr']:.2f}, about {ev['slope']:.3g} N m per rad/s): viscous friction at the hub (bearing and "
            f"motor losses, −b·θ̇). Fitted b = {fmt(b, sb, 'N m s/rad')}. " + before_after(fit))


SIGNATURE = Signature(
    id="hub_viscous_friction", kinds=("flexible_arm",), vector=("coefficient",),
    to_params=lambda v, ctx: {"coefficient": float(v[0])},
    probe=lambda ctx: np.array([0.02]),
    bounds=lambda ctx: (np.array([0.0]), np.array([2.0])),
    evidence=evidence, explain=explain,
)
