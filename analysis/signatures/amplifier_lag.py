"""Amplifier lag: the delivered torque follows the command through a first-order lag."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from analysis.spectra import lag_estimate


def evidence(ctx) -> dict:
    return lag_estimate(ctx)


def explain(fit: dict, ev: dict, ctx) -> str:
    T, sT = fit["params"]["time_constant"], fit["sigma"].get("time_constant")
    return (f"The residual follows the rate of change of the torque command: the arm answers a change of torque "
            f"later than the model (by about {1e3 * ev['lag_s']:.2g} ms at low frequency) and answers fast changes "
            f"less strongly, as a first-order lag does. The amplifier delivers the torque through a lag "
            f"τ·dτ_d/dt = u − τ_d with τ = {fmt(1e3 * T, None if sT is None else 1e3 * sT, 'ms')}. " + before_after(fit))


SIGNATURE = Signature(
    id="amplifier_lag", kinds=("flexible_arm",), vector=("time_constant",),
    to_params=lambda v, ctx: {"time_constant": float(v[0])},
    probe=lambda ctx: np.array([0.002]),
    bounds=lambda ctx: (np.array([0.0]), np.array([0.1])),
    evidence=evidence, explain=explain,
)
