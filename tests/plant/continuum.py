"""The continuum reference of the released arm: the Euler–Bernoulli frequency equation with its hub, tip
mass and tip inertia, for complex s (damped modes). Written from the beam equation and Hamilton's
principle; shares no code with plant.flexarm (neither the assumed modes nor plant.flexarm.exact)."""

from __future__ import annotations

import numpy as np


def continuum_det(s: complex, rig, hub_impedance, viscoelastic: float = 0.0) -> complex:
    """det of the 4×4 boundary matrix of EI Y'''' + ρA s² Y = 0 on [0, L], Y = Σ c·{cosh, sinh, cos, sin}(kx).

    Hamilton's principle for the hub (J_h, driven through ``hub_impedance(s)``, N m s/rad · s), the beam and
    the tip (M, J_p) gives, with θ = Y'(0):
      Y(0) = 0;  EI Y''(0) = (J_h s² + Z(s)) Y'(0);  EI Y''(L) = −J_p s² Y'(L);  EI Y'''(L) = M s² Y(L).
    A Kelvin–Voigt material (σ = E(ε + β ε̇), β = ``viscoelastic`` in s) turns EI into EI(1 + βs) in the
    beam equation and in every moment and shear.
    """
    L, rA = rig.arm.length, rig.arm.rho_a
    EI = rig.arm.ei * (1.0 + viscoelastic * s)
    M, Jp, Jh = rig.tip.mass, rig.tip.inertia, rig.hub.inertia
    k = (-(s * s) * rA / EI) ** 0.25

    def d(x, n):
        ch, sh, c, sn = np.cosh(k * x), np.sinh(k * x), np.cos(k * x), np.sin(k * x)
        return np.array([[ch, sh, c, sn], [sh, ch, -sn, c], [ch, sh, -c, -sn], [sh, ch, sn, -c]][n]) * k**n

    rows = [d(0, 0), EI * d(0, 2) - (Jh * s * s + hub_impedance(s)) * d(0, 1),
            EI * d(L, 2) + Jp * s * s * d(L, 1), EI * d(L, 3) - M * s * s * d(L, 0)]
    return complex(np.linalg.det(np.array(rows)))


def secant_root(f, s0: complex) -> complex:
    """A root of f near s0 (secant iteration, relative step 1e-13)."""
    s1 = s0 * (1 + 1e-4)
    f0, f1 = f(s0), f(s1)
    for _ in range(60):
        s0, f0, s1 = s1, f1, s1 - f1 * (s1 - s0) / (f1 - f0)
        f1 = f(s1)
        if abs(s1 - s0) < 1e-13 * abs(s1):
            break
    return s1
