"""SCARA viscous friction: each joint's torque residual is proportional to −q̇."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, correlation, fmt

UNITS = ("N m s/rad", "N m s/rad", "N s/m")


def evidence(ctx) -> dict:
    w = ctx.windows
    r, v = w["tau_res"], w["qd"]
    slope = [float(-(v[:, j] @ r[:, j]) / max(v[:, j] @ v[:, j], 1e-300)) for j in range(3)]
    return {"corr": [correlation(r[:, j], -v[:, j]) for j in range(3)], "slope": slope}


def explain(fit: dict, ev: dict, ctx) -> str:
    b = fit["params"]["coefficients"]
    s = fit["sigma"].get("coefficients") or [None] * 3
    parts = ", ".join(f"joint {j + 1}: {fmt(b[j], s[j], UNITS[j])}" for j in range(3))
    corr = ", ".join(f"{c:.2f}" for c in ev["corr"])
    return (f"The torque each joint needs beyond the rigid-body dynamics grows with that joint's own speed and "
            f"opposes it (correlation with −q̇ per joint: {corr}): viscous friction in the harmonic drives and the "
            f"ball screw. Fitted coefficients {parts}. " + before_after(fit))


SIGNATURE = Signature(
    id="joint_viscous_friction", kinds=("scara",), vector=("coefficients",),
    to_params=lambda v, ctx: {"coefficients": [float(x) for x in v]},
    probe=lambda ctx: np.array([1.0, 0.5, 5.0]),
    bounds=lambda ctx: (np.zeros(3), np.full(3, 200.0)),
    evidence=evidence, explain=explain,
)
