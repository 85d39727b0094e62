"""Sensor delay: every measured channel lags the truth by the same pure delay."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from analysis.spectra import lag_estimate


def evidence(ctx) -> dict:
    return lag_estimate(ctx)


def explain(fit: dict, ev: dict, ctx) -> str:
    d, sd = fit["params"]["delay"], fit["sigma"].get("delay")
    chans = "every channel" if ctx.rig.kind == "scara" else "θ, θ̇ and all three strains alike"
    return (f"The measurements lag the model's prediction by about {1e3 * ev['lag_s']:.2g} ms in {chans}, at "
            f"every frequency: the residual is the prediction's own rate of change times a constant time, as a "
            f"pure delay in the sensing path (filtering, bus latency) makes it. Fitted delay "
            f"{fmt(1e3 * d, None if sd is None else 1e3 * sd, 'ms')}. " + before_after(fit))


SIGNATURE = Signature(
    id="sensor_delay", kinds=("flexible_arm", "scara"), vector=("delay",),
    to_params=lambda v, ctx: {"delay": float(v[0])},
    probe=lambda ctx: np.array([0.002]),
    bounds=lambda ctx: (np.array([0.0]), np.array([0.1])),
    evidence=evidence, explain=explain,
)
