"""Structural damping: the measured vibration decays, the model's keeps ringing."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from analysis.spectra import band_fraction, mode_frequencies


def evidence(ctx) -> dict:
    f = mode_frequencies(ctx.family)
    e = ctx.data.Y[ctx.family.burn:, 2:] - ctx.nominal.pred[ctx.family.burn:, 2:]
    frac = band_fraction(e, ctx.data.h, f, rel_width=0.08)
    return {"freqs": f, "fraction": frac}


def explain(fit: dict, ev: dict, ctx) -> str:
    z, sz = fit["params"]["ratio"], fit["sigma"].get("ratio")
    fs = ", ".join(f"{x:.1f}" for x in ev["freqs"])
    return (f"{100 * ev['fraction']:.0f} % of the strain prediction error sits at the beam's own frequencies "
            f"({fs} Hz): the measured vibration dies out while the undamped model keeps ringing. That is "
            f"structural damping in the beam (2ζω on every bending mode). Fitted ζ = {fmt(z, sz, '')}. "
            + before_after(fit))


SIGNATURE = Signature(
    id="modal_damping", kinds=("flexible_arm",), vector=("ratio",),
    to_params=lambda v, ctx: {"ratio": float(v[0])},
    probe=lambda ctx: np.array([0.01]),
    bounds=lambda ctx: (np.array([0.0]), np.array([0.3])),
    evidence=evidence, explain=explain,
)
