"""An unknown mass at the tip: slower vibration and a heavier hub."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from plant.flexarm.model import system_frequencies_hz


def evidence(ctx) -> dict:
    fam = ctx.family
    f0 = system_frequencies_hz(fam.plant(fam.truth([])).model)
    return {"freqs": f0}


def explain(fit: dict, ev: dict, ctx) -> str:
    m, sm = fit["params"]["mass"], fit["sigma"].get("mass")
    fam = ctx.family
    from plant.effects import Effect
    f1 = system_frequencies_hz(fam.plant(fam.truth([Effect("tip_payload", {"mass": m})])).model)
    moves = ", ".join(f"{a:.2f} → {b:.2f} Hz" for a, b in zip(ev["freqs"], f1))
    return (f"The measured beam vibrates more slowly than the model and the hub turns less per newton-metre: "
            f"the prediction error in θ and in the strains is what extra inertia at the tip would cause. An extra "
            f"tip mass of {fmt(m, sm, 'kg')} (tip {ctx.rig.tip.mass:g} → {ctx.rig.tip.mass + m:.3g} kg) moves the "
            f"hub-free modes {moves}. " + before_after(fit))


SIGNATURE = Signature(
    id="tip_payload", kinds=("flexible_arm",), vector=("mass",),
    to_params=lambda v, ctx: {"mass": float(v[0])},
    probe=lambda ctx: np.array([0.1 * max(ctx.rig.tip.mass, 0.1 * ctx.rig.arm.mass)]),
    bounds=lambda ctx: (np.array([0.0]), np.array([max(1.0, 3.0 * ctx.rig.arm.mass)])),
    evidence=evidence, explain=explain,
)
