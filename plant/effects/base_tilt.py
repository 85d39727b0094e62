"""The plane of motion is tilted by α, so gravity acts on the arm.

With ψ the hub angle that points downhill, a beam point at r = R(θ)[x, u]
has potential −g sin α (r · ê_ψ), so the arm's potential is
V = −g sin α [m₁ cos(θ − ψ) − wᵀq sin(θ − ψ)] with m₁ = ρAL²/2 + ML and
wᵢ = ∫ρAφᵢ + Mφᵢ(L). The generalised forces are
Q_θ = −g sin α [m₁ sin(θ − ψ) + wᵀq cos(θ − ψ)] and
Q_q = −g sin α · w sin(θ − ψ). The rotor and hub are symmetric about the axis.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numba import njit

from plant.effects.base import EffectDef, ParamDef

GRAVITY = 9.81  # m/s²


@njit(cache=True, _nrt=False)
def tilt_forces(theta: float, q: np.ndarray, w: np.ndarray, m1: float, g_sin: float,
                psi: float, out_q: np.ndarray) -> float:
    """Q_θ (returned, N m) and Q_q (written to ``out_q``, N) of the tilted plane."""
    s, c = math.sin(theta - psi), math.cos(theta - psi)
    wq = 0.0
    for i in range(q.shape[0]):
        wq += w[i] * q[i]
        out_q[i] = -g_sin * w[i] * s
    return -g_sin * (m1 * s + wq * c)


def potential(theta: float, q: np.ndarray, w: np.ndarray, m1: float, g_sin: float, psi: float) -> float:
    """V (J), for energy checks."""
    return -g_sin * (m1 * math.cos(theta - psi) - float(w @ q) * math.sin(theta - psi))


EFFECT = EffectDef(
    id="base_tilt",
    kinds=("flexible_arm",),
    params=(
        ParamDef("angle", "rad", lambda rig: (0.0, 0.35), doc="tilt of the plane of motion"),
        ParamDef("azimuth", "rad", lambda rig: (-2 * math.pi, 2 * math.pi),
                 doc="hub angle θ pointing downhill (default −π/2)"),
    ),
    apply=lambda truth, p, rig: replace(truth, tilt_angle=p["angle"],
                                        tilt_azimuth=p.get("azimuth", truth.tilt_azimuth)),
    physics="the plane of motion is tilted, so gravity acts on the arm",
    optional=("azimuth",),
)
