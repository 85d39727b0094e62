"""Hub compliance: a torsional spring between rotor and clamp (θ measured on the motor side)."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from analysis.spectra import peak_frequency


def evidence(ctx) -> dict:
    fam = ctx.family
    e = ctx.data.Y[fam.burn:, 1] - ctx.nominal.pred[fam.burn:, 1]
    return {"peak_hz": peak_frequency(e[:, None], ctx.data.h, fmin=5.0)}


def explain(fit: dict, ev: dict, ctx) -> str:
    k = fit["params"]["stiffness"]
    c, sc = fit["vector"][0], fit["vector_sigma"][0] if fit["vector_sigma"] is not None else None
    sk = k * sc / c if sc is not None and c > 0 else None
    J = ctx.rig.motor.rotor_inertia_or_default(ctx.rig.hub.inertia)
    return (f"The motor-side rate θ̇ rings at about {ev['peak_hz']:.0f} Hz, where the rigid-drive model has no mode, "
            f"and the beam's strain responds to the torque later than the motor angle does: the rotor and the beam "
            f"clamp are joined by a spring, not rigidly. Fitted torsional stiffness k = {fmt(k, sk, 'N m/rad')} "
            f"(rotor inertia {J:.3g} kg m², so the rotor rings near {np.sqrt(k / J) / (2 * np.pi):.0f} Hz against the arm). "
            + before_after(fit))


SIGNATURE = Signature(
    id="hub_compliance", kinds=("flexible_arm",), vector=("flexibility",),
    to_params=lambda v, ctx: {"stiffness": float(1.0 / max(v[0], 1e-5))},
    probe=lambda ctx: np.array([1.0 / 300.0]),
    bounds=lambda ctx: (np.array([1e-5]), np.array([2.0])),
    grid=lambda ctx: [np.array([1.0 / k]) for k in (2000.0, 300.0, 60.0, 12.0)],
    smooth=False, evidence=evidence, explain=explain,
)
