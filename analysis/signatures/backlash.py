"""Backlash: a dead band between motor and hub, felt when the torque reverses."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt


def evidence(ctx) -> dict:
    fam = ctx.family
    u = ctx.data.U[:, 0]
    rev = np.flatnonzero(np.diff(np.sign(u)) != 0)
    e = np.sum(((ctx.data.Y - ctx.nominal.pred) / ctx.data.scale) ** 2, axis=1)
    near = np.zeros(len(u), bool)
    for i in rev:
        near[i:i + int(0.05 / ctx.data.h)] = True
    near[:fam.burn] = False
    far = ~near
    far[:fam.burn] = False
    ratio = float(e[near].mean() / max(e[far].mean(), 1e-300)) if near.any() and far.any() else 1.0
    return {"reversals": int(rev.size), "ratio": ratio}


def explain(fit: dict, ev: dict, ctx) -> str:
    b, sb = fit["params"]["width"], fit["sigma"].get("width")
    return (f"The prediction error concentrates in the 50 ms after the torque changes sign ({ev['ratio']:.1f}× the "
            f"error elsewhere, over {ev['reversals']} reversals): after each reversal the motor turns freely for a while "
            f"before it takes up the load, so the beam answers late and then with a knock. That is backlash, a dead "
            f"band of {fmt(np.degrees(b), None if sb is None else np.degrees(sb), '°')} "
            f"({fmt(1e3 * b, None if sb is None else 1e3 * sb, 'mrad')}) between motor and hub. " + before_after(fit))


SIGNATURE = Signature(
    id="backlash", kinds=("flexible_arm",), vector=("width",),
    to_params=lambda v, ctx: {"width": float(v[0])},
    probe=lambda ctx: np.array([0.005]),
    bounds=lambda ctx: (np.array([0.0]), np.array([0.2])),
    grid=lambda ctx: [np.array([w]) for w in np.geomspace(5e-4, 0.1, 9)],
    smooth=False, evidence=evidence, explain=explain,
)
