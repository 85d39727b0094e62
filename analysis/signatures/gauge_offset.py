"""Gauge offsets: a constant bias on each strain channel."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt


def evidence(ctx) -> dict:
    fam = ctx.family
    e = ctx.data.Y[fam.burn:, 2:] - ctx.nominal.pred[fam.burn:, 2:]
    mean = e.mean(axis=0)
    return {"mean": mean, "z": mean / np.maximum(ctx.data.sigma[2:], 1e-15)}


def explain(fit: dict, ev: dict, ctx) -> str:
    off, so = fit["params"]["offsets"], fit["sigma"].get("offsets") or [None] * len(fit["params"]["offsets"])
    parts = ", ".join(f"ε{k + 1} {fmt(1e6 * o, None if s is None else 1e6 * s, 'µε')}"
                      for k, (o, s) in enumerate(zip(off, so)))
    return (f"The strain residual does not average to zero: each gauge reads a constant amount off what the "
            f"beam's motion explains (mean residual {', '.join(f'{1e6 * m:+.2g} µε' for m in ev['mean'])}), "
            f"including when the beam is at rest. That is a bias of the bridges (imbalance, drift), not "
            f"dynamics. Fitted offsets: {parts}. " + before_after(fit))


def _n(ctx) -> int:
    return len(ctx.rig.gauges.positions)


SIGNATURE = Signature(
    id="gauge_offset", kinds=("flexible_arm",), vector=("offsets",),
    to_params=lambda v, ctx: {"offsets": [float(x) for x in v]},
    probe=lambda ctx: np.full(_n(ctx), 2.0 * float(np.mean(ctx.data.sigma[2:]))),
    bounds=lambda ctx: (np.full(_n(ctx), -2e-3), np.full(_n(ctx), 2e-3)),
    evidence=evidence, explain=explain,
)
