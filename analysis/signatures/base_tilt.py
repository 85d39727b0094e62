"""A tilted base: the torque residual is a sine of the hub angle (gravity)."""

from __future__ import annotations

import math

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt


def _params(v, ctx) -> dict:
    a = float(np.hypot(v[0], v[1]))
    return {"angle": min(a, 0.35), "azimuth": float(math.atan2(v[1], v[0])) if a > 0 else -math.pi / 2}


def evidence(ctx) -> dict:
    w = ctx.windows
    X = np.column_stack([np.sin(w["theta"]), np.cos(w["theta"])])
    if len(w["d"]) < 4:
        return {"amplitude": 0.0, "r2": 0.0, "range": 0.0}
    c, *_ = np.linalg.lstsq(X, w["d"], rcond=None)
    fit = X @ c
    ss = float(np.sum((w["d"] - w["d"].mean()) ** 2))
    return {"amplitude": float(np.hypot(*c)), "r2": float(1 - np.sum((w["d"] - fit) ** 2) / ss) if ss > 0 else 0.0,
            "range": float(np.ptp(w["theta"]))}


def explain(fit: dict, ev: dict, ctx) -> str:
    a, sa = fit["params"]["angle"], fit["sigma"].get("angle")
    psi = fit["params"]["azimuth"]
    return (f"The torque residual varies with the hub angle like a sine (amplitude about {ev['amplitude']:.3g} N m; "
            f"it explains {100 * max(ev['r2'], 0):.0f} % of the residual's variation over the {ev['range']:.2f} rad the hub "
            f"covered), the way gravity pulls a pendulum. The plane of motion is tilted by "
            f"{fmt(math.degrees(a), None if sa is None else math.degrees(sa), '°')} and the arm hangs at "
            f"θ = {math.degrees(psi):.0f}°. " + before_after(fit))


SIGNATURE = Signature(
    id="base_tilt", kinds=("flexible_arm",), vector=("angle_x", "angle_y"),
    to_params=_params,
    probe=lambda ctx: np.array([0.01, 0.01]),
    bounds=lambda ctx: (np.array([-0.35, -0.35]), np.array([0.35, 0.35])),
    evidence=evidence, explain=explain,
)
