"""SCARA payload: the quill carries more than its own mass (f₃ holds more weight; links 1–2 heavier)."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt


def evidence(ctx) -> dict:
    w = ctx.windows
    g = ctx.rig.gravity
    f3 = w["tau_res"][:, 2]
    return {"f3_excess": float(np.mean(f3)), "mass_static": float(np.mean(f3) / (g + np.mean(w["qdd"][:, 2])))}


def explain(fit: dict, ev: dict, ctx) -> str:
    m, sm = fit["params"]["mass"], fit["sigma"].get("mass")
    return (f"Joint 3 needs {ev['f3_excess']:.3g} N more force than the quill's weight and acceleration explain "
            f"(about {ev['mass_static']:.3g} kg at g), and joints 1–2 need more torque to accelerate the arm than the "
            f"model's inertia: an unknown mass rides at the end effector. Fitted payload {fmt(m, sm, 'kg')} "
            f"(quill {ctx.rig.link3.mass:g} → {ctx.rig.link3.mass + m:.3g} kg). " + before_after(fit))


SIGNATURE = Signature(
    id="payload", kinds=("scara",), vector=("mass",),
    to_params=lambda v, ctx: {"mass": float(v[0])},
    probe=lambda ctx: np.array([0.5]),
    bounds=lambda ctx: (np.array([0.0]), np.array([50.0])),
    evidence=evidence, explain=explain,
)
