"""Exact continuum references: the frequency equations of the arm, solved on their own.

The reference beside every assumed-modes value (``armlab modes``, the
identification, ``bench/fidelity.py``). Deliberately independent of the
assumed-modes code (``plant.flexarm.modes`` finds its roots from a
bounded-basis 4×4 determinant and builds Ritz matrices by quadrature): here
the closed forms of physics-notes §2 are evaluated directly and bracketed on
their own grid,

* hub locked (clamped root, tip mass μ and tip inertia j), (2.3):
  F_cf(β) = 1 + cos β cosh β + μβ(cos β sinh β − sin β cosh β)
            − jβ³(sin β cosh β + cos β sinh β) + μjβ⁴(1 − cos β cosh β)
* hub free (pinned root with hub inertia η), (2.4):
  F_pf(β) = ηβ³ F_cf(β) + G(β),
  G = sin β cosh β − cos β sinh β + 2μβ sin β sinh β + 2jβ³ cos β cosh β
      + μjβ⁴(cos β sinh β − sin β cosh β)

with μ = M/(ρAL), j = J_p/(ρAL³), η = I_h/(ρAL³) and ω = β²√(EI/(ρAL⁴)).
Both are divided by cosh β (and F_pf by 1 + ηβ³) before the root search, so
they stay O(1) for large β and any hub: the zeros are unchanged.

The exact hub-free mode shapes' curvature (what a gauge reads) comes from
the null vector of the 4×4 boundary-condition matrix written in the
textbook basis (sin, cos, sinh, cosh), again not the bounded basis of
``plant.flexarm.modes``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

HUBS = ("free", "locked")


def _scaled(beta, mu: float, j: float, eta: float | None):
    """F_cf/cosh β (eta None: hub locked) or F_pf/(cosh β (1 + ηβ³)), elementwise."""
    b = np.asarray(beta, dtype=float)
    c, s, t, se = np.cos(b), np.sin(b), np.tanh(b), 1.0 / np.cosh(b)
    fcf = se + c + mu * b * (c * t - s) - j * b**3 * (s + c * t) + mu * j * b**4 * (se - c)
    if eta is None:
        return fcf
    g = s - c * t + 2 * mu * b * s * t + 2 * j * b**3 * c + mu * j * b**4 * (c * t - s)
    return (eta * b**3 * fcf + g) / (1.0 + eta * b**3)


def frequency_roots(n: int, mu: float, j: float, eta: float | None) -> np.ndarray:
    """The first ``n`` nonzero roots βL, ascending; ``eta`` None for the hub-locked (clamped) equation.

    Bracketed on a grid of step 0.002 (consecutive roots are ≳ 1 apart) and
    refined with Brent's method to 1e-13.
    """
    if n < 1:
        raise ValueError(f"n = {n}: need at least one root")
    out: list[float] = []
    lo = 1e-3
    while len(out) < n:
        grid = np.arange(lo, lo + 3.5 * (n + 1), 0.002)
        f = _scaled(grid, mu, j, eta)
        for i in np.flatnonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0):
            out.append(brentq(lambda b: float(_scaled(b, mu, j, eta)), grid[i], grid[i + 1],
                              xtol=1e-13, rtol=1e-15, maxiter=200))
        lo = float(grid[-1])
        if lo > 10.0 * (n + 2) * math.pi:
            raise RuntimeError(f"found only {len(out)} of {n} roots below β = {lo:.1f}")
    return np.array(out[:n])


def groups(ei: float, rho_a: float, length: float, hub_inertia: float, tip_mass: float,
           tip_inertia: float) -> tuple[float, float, float, float]:
    """(μ, j, η, √(EI/(ρAL⁴)) in 1/s) of physics-notes §2."""
    L = length
    return (tip_mass / (rho_a * L), tip_inertia / (rho_a * L**3), hub_inertia / (rho_a * L**3),
            math.sqrt(ei / (rho_a * L**4)))


def beam_frequencies_hz(n: int, hub: str, ei: float, rho_a: float, length: float, hub_inertia: float,
                        tip_mass: float = 0.0, tip_inertia: float = 0.0) -> np.ndarray:
    """Exact flexible-mode frequencies (Hz, (n,)) of a uniform beam on a hub; ``hub`` "free" or "locked".

    SI inputs: EI (N m²), ρA (kg/m), L (m), I_h (kg m², beam excluded), M (kg), J_p (kg m²).
    """
    if hub not in HUBS:
        raise ValueError(f"hub {hub!r}: must be 'free' or 'locked'")
    mu, j, eta, w0 = groups(ei, rho_a, length, hub_inertia, tip_mass, tip_inertia)
    beta = frequency_roots(n, mu, j, eta if hub == "free" else None)
    return beta**2 * w0 / (2 * math.pi)


def exact_frequencies_hz(rig, n: int, hub: str = "free") -> np.ndarray:
    """Exact continuum frequencies (Hz, (n,)) of a flexible-arm rig, hub ``free`` (torque input) or ``locked``."""
    a = rig.arm
    return beam_frequencies_hz(n, hub, a.ei, a.rho_a, a.length, rig.hub.inertia, rig.tip.mass, rig.tip.inertia)


def _bc_matrix(b: float, mu: float, j: float, eta: float | None) -> np.ndarray:
    """BCs of r = A sin βξ + B cos βξ + C sinh βξ + D cosh βξ (derivatives in ξ), rows scaled by e^{−β} at the tip."""
    def d(k: int, xi: float) -> np.ndarray:
        x = b * xi
        s, c, sh, ch = math.sin(x), math.cos(x), math.sinh(x), math.cosh(x)
        rows = [(s, c, sh, ch), (c, -s, ch, sh), (-s, -c, sh, ch), (-c, s, ch, sh)]
        return b**k * np.array(rows[k])
    b4 = b**4
    if eta is None:
        root = [d(0, 0.0), d(1, 0.0)]
    else:  # r(0) = 0, r''(0) = −ηβ⁴ r'(0)
        root = [d(0, 0.0), d(2, 0.0) + eta * b4 * d(1, 0.0)]
    sc = math.exp(-b)
    tip = [sc * (d(2, 1.0) - j * b4 * d(1, 1.0)), sc * (d(3, 1.0) + mu * b4 * d(0, 1.0))]
    M = np.array(root + tip)
    return M / np.linalg.norm(M, axis=1, keepdims=True)


def exact_curvature(rig, n: int, x, hub: str = "free") -> np.ndarray:
    """Curvature shapes r''(x) of the exact modes at x (m), shape (n, len(x)), each scaled to max |·| = 1 at x.

    Only ratios are meaningful (a gauge reads ε = (t/2)u''); the sign is fixed
    so that the largest-magnitude entry is positive.
    """
    a = rig.arm
    mu, j, eta, _ = groups(a.ei, a.rho_a, a.length, rig.hub.inertia, rig.tip.mass, rig.tip.inertia)
    beta = frequency_roots(n, mu, j, eta if hub == "free" else None)
    xi = np.atleast_1d(np.asarray(x, float)) / a.length
    out = np.empty((n, xi.size))
    for i, b in enumerate(beta):
        _, _, vt = np.linalg.svd(_bc_matrix(float(b), mu, j, eta if hub == "free" else None))
        A, B, C, D = vt[-1]
        bx = b * xi
        out[i] = b**2 * (-A * np.sin(bx) - B * np.cos(bx) + C * np.sinh(bx) + D * np.cosh(bx))
        k = int(np.argmax(np.abs(out[i])))
        out[i] /= out[i, k]
    return out
