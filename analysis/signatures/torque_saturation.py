"""Torque saturation: large commands deliver less than commanded."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, correlation, fmt


def _umax(ctx) -> float:
    return float(np.max(np.abs(ctx.data.U[:, 0])))


def evidence(ctx) -> dict:
    w = ctx.windows
    big = w["umax"] > 0.8 * _umax(ctx)
    excess = np.sign(w["u"]) * np.maximum(w["umax"] - 0.8 * _umax(ctx), 0.0)
    return {"corr": correlation(w["d"], -excess) if big.any() else 0.0, "umax": _umax(ctx),
            "share": float(np.mean(np.abs(ctx.data.U[:, 0]) > 0.9 * _umax(ctx)))}


def explain(fit: dict, ev: dict, ctx) -> str:
    L, sL = fit["params"]["limit"], fit["sigma"].get("limit")
    return (f"The model overshoots exactly where the command is largest: the torque residual opposes the "
            f"command in windows where |u| comes near its maximum of {ev['umax']:.3g} N m (correlation "
            f"{ev['corr']:.2f}) and vanishes elsewhere. The amplifier clips the delivered torque at "
            f"{fmt(L, sL, 'N m')}, below the rig's peak torque of {ctx.rig.motor.peak_torque:g} N m. " + before_after(fit))


def _grid(ctx):
    um = _umax(ctx)
    return [np.array([f * um]) for f in np.geomspace(0.05, 0.97, 9)]


SIGNATURE = Signature(
    id="torque_saturation", kinds=("flexible_arm",), vector=("limit",),
    to_params=lambda v, ctx: {"limit": float(min(v[0], ctx.rig.motor.peak_torque))},
    probe=lambda ctx: np.array([0.7 * _umax(ctx)]),
    bounds=lambda ctx: (np.array([max(1e-3, 0.05 * _umax(ctx))]),
                        np.array([min(ctx.rig.motor.peak_torque, _umax(ctx))])),
    grid=_grid, smooth=False, evidence=evidence, explain=explain,
)
