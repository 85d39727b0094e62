"""A bending mode beyond the model: strain the model's N modes cannot produce at all."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after
from analysis.spectra import peak_frequency
from plant.flexarm.model import arm_model, system_frequencies_hz
from plant.flexarm.strain import strain_inverse


def evidence(ctx) -> dict:
    fam = ctx.family
    m = fam.plant(fam.truth([])).model
    if m.C_eps.shape[0] <= m.n_modes:
        return {"null_fraction": 0.0, "peak_hz": float("nan"), "next_hz": float("nan")}
    P = strain_inverse(m.C_eps).residual
    eps = ctx.data.Y[fam.burn:, 2:]
    null = (eps - eps.mean(axis=0)) @ P.T  # the part no combination of N modes explains
    noise = ctx.data.sigma[2:]
    frac = float(np.mean(null**2) / max(np.mean((eps - eps.mean(axis=0)) ** 2), 1e-300))
    snr = float(np.sqrt(np.mean(null**2)) / np.sqrt(np.mean(noise**2)))
    nxt = system_frequencies_hz(arm_model(fam.rig, modes=m.n_modes + 1))
    return {"null_fraction": frac, "snr": snr, "peak_hz": peak_frequency(null, ctx.data.h, fmin=1.0),
            "next_hz": float(nxt[m.n_modes]) if len(nxt) > m.n_modes else float("nan")}


def explain(fit: dict, ev: dict, ctx) -> str:
    n = int(fit["params"]["count"])
    N = ctx.rig.model.modes
    return (f"Part of the measured strain ({100 * ev['null_fraction']:.2g} % of its variance, {ev['snr']:.1f}× the gauge "
            f"noise) lies in the direction across the three gauges that no combination of the model's {N} mode "
            f"shapes can produce; it rings near {ev['peak_hz']:.1f} Hz (mode {N + 1} of the beam is at "
            f"{ev['next_hz']:.1f} Hz). The beam has bending modes beyond the model's: {n} more "
            f"({N} → {N + n} modes). " + before_after(fit))


SIGNATURE = Signature(
    id="extra_mode", kinds=("flexible_arm",), vector=("count",),
    to_params=lambda v, ctx: {"count": int(round(float(v[0])))},
    probe=lambda ctx: np.array([1.0]),
    bounds=lambda ctx: (np.array([1.0]), np.array([float(max(1, min(3, 10 - ctx.rig.model.modes)))])),
    grid=lambda ctx: [np.array([float(c)]) for c in range(1, max(1, min(3, 10 - ctx.rig.model.modes)) + 1)],
    smooth=False, evidence=evidence, explain=explain,
)
