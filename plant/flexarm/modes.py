"""Euler–Bernoulli beam modes: frequency equations, roots and mode shapes.

Seed 000 §2 (eq. 23–34), corrected as in physics-notes.md §2 and §6 F13–F16.
With ξ = x/L and β = β₀L the spatial equation is r'''' = β⁴r (derivatives in
ξ), ω = β²√(EI/(ρAL⁴)) (2.1).

Numerics. The textbook basis (sin, cos, sinh, cosh) overflows and cancels for
high modes: at mode 10 (β ≈ 32) ``cosh βξ − σ sinh βξ`` loses ~14 digits. We
use the bounded basis

    b(ξ) = [cos βξ, sin βξ, e^{−βξ}, e^{β(ξ−1)}]

in which every term is ≤ 1 on [0, 1]. Boundary conditions are rows of a 4×4
matrix in this basis, with the k-th derivative scaled by β⁻ᵏ so all rows are
O(1). Its determinant has the same zeros as the closed forms (2.3) and (2.4)
for β > 0 (it differs from them by a positive factor), the roots are
bracketed on a fine grid and refined with Brent's method, and each mode shape
is the null vector of the matrix (SVD). The closed forms are kept as
independent checks (``f_clamped_free``, ``f_pinned_hub``).

End conditions (nondimensional groups μ = M/(ρAL), j = J/(ρAL³),
η = I_h/(ρAL³); physics-notes §2):

* ``clamped``: r = 0, r' = 0
* ``pinned`` with rotary inertia η at the end: r = 0, EIu'' = ±I ü'
* ``free`` with point mass μ and rotary inertia j: EIu'' = ∓J ü', EIu''' = ±M ü

Mode sets for the arm (``arm_modes``):

* ``"clamped-free"``: hub locked; tip mass and tip inertia in the tip BCs.
* ``"pinned-free"``: hub inertia η in the root BC (the "unconstrained" modes),
  shifted to the rotating frame φ = r − ξ r'(0) (seed eq. 32, physics-notes
  (2.6)), so φ(0) = φ'(0) = 0 and θ stays a separate coordinate.

Normalisation (2.7): ∫₀¹ φ̂² dξ = 1 (so ∫ρAφ² dx = m_b), sign φ(L) > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq

ENDS = ("clamped", "pinned", "free")


@dataclass(frozen=True)
class End:
    """One beam end: kind and the nondimensional inertias attached to it.

    ``mass`` (μ) acts only on a free end; ``inertia`` (j or η) on a pinned or
    free end.
    """

    kind: str
    mass: float = 0.0
    inertia: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ENDS:
            raise ValueError(f"end kind {self.kind!r}: must be one of {ENDS}")


def _rows(beta, xi: float, k: int) -> np.ndarray:
    """β⁻ᵏ dᵏb/dξᵏ at ξ for the bounded basis; shape (..., 4) for β of shape (...)."""
    beta = np.asarray(beta, dtype=float)
    ph = beta * xi + k * math.pi / 2
    return np.stack([np.cos(ph), np.sin(ph), (-1.0) ** k * np.exp(-beta * xi),
                     np.exp(beta * (xi - 1.0))], axis=-1)


def _end_rows(beta, end: End, at_root: bool) -> np.ndarray:
    """The two BC rows of one end, shape (..., 2, 4), each scaled to O(1)."""
    beta = np.asarray(beta, dtype=float)
    xi = 0.0 if at_root else 1.0
    d = [_rows(beta, xi, k) for k in range(4)]
    sgn = 1.0 if at_root else -1.0  # the inertia terms change sign between the ends
    if end.kind == "clamped":
        return np.stack([d[0], d[1]], axis=-2)
    b3 = (beta**3)[..., None]
    # moment condition, r'' = -+ (j or eta) beta^4 r'  ->  D2 +- (j or eta) beta^3 D1 = 0
    rot = (d[2] + sgn * end.inertia * b3 * d[1]) / (1.0 + end.inertia * b3)
    if end.kind == "pinned":
        return np.stack([d[0], rot], axis=-2)
    # shear condition of a free end, r''' = +- mu beta^4 r  ->  D3 -+ mu beta D0 = 0
    b1 = beta[..., None]
    return np.stack([rot, (d[3] - sgn * end.mass * b1 * d[0]) / (1.0 + end.mass * b1)], axis=-2)


def bc_matrix(beta, root: End, tip: End) -> np.ndarray:
    """Boundary-condition matrix in the bounded basis, shape (..., 4, 4), rows O(1)."""
    return np.concatenate([_end_rows(beta, root, True), _end_rows(beta, tip, False)], axis=-2)


def _det(beta: float, root: End, tip: End) -> float:
    return float(np.linalg.det(bc_matrix(beta, root, tip)))


def roots(root: End, tip: End, n: int, beta_min: float = 1e-2) -> np.ndarray:
    """The first ``n`` nonzero roots βL of the frequency equation, ascending.

    Rigid-body roots (β = 0) are excluded. Roots are bracketed by sign changes
    of the bounded determinant on a grid of step 0.005 (consecutive roots of
    these problems are ≳ 1 apart, so none is missed or found twice) and
    refined with Brent's method to 1e-14.
    """
    if n < 1:
        raise ValueError(f"n = {n}: need at least one mode")
    found: list[float] = []
    start = beta_min
    while len(found) < n:
        grid = np.arange(start, start + 4.0 * (n + 1), 0.005)
        f = np.linalg.det(bc_matrix(grid, root, tip))
        for i in np.flatnonzero(f[:-1] * f[1:] <= 0.0):
            if f[i] == 0.0:
                found.append(float(grid[i]))
            elif f[i + 1] != 0.0:
                found.append(brentq(_det, grid[i], grid[i + 1], args=(root, tip),
                                    xtol=1e-14, rtol=1e-15, maxiter=200))
        start = float(grid[-1])
        if start > 8.0 * (n + 2) * math.pi:
            raise RuntimeError(f"found only {len(found)} of {n} roots below β = {start:.1f}")
    return np.array(found[:n])


# --------------------------------------------------------------------------- closed forms
def f_clamped_free(beta, mu: float = 0.0, j: float = 0.0):
    """Closed-form frequency function (2.3), clamped root, free tip with μ, j."""
    b = np.asarray(beta, dtype=float)
    c, s, ch, sh = np.cos(b), np.sin(b), np.cosh(b), np.sinh(b)
    return (1 + c * ch + mu * b * (c * sh - s * ch) - j * b**3 * (s * ch + c * sh)
            + mu * j * b**4 * (1 - c * ch))


def f_pinned_hub(beta, eta: float, mu: float = 0.0, j: float = 0.0):
    """Closed-form frequency function (2.4), pinned root with hub inertia η."""
    b = np.asarray(beta, dtype=float)
    c, s, ch, sh = np.cos(b), np.sin(b), np.cosh(b), np.sinh(b)
    g = (s * ch - c * sh + 2 * mu * b * s * sh + 2 * j * b**3 * c * ch
         + mu * j * b**4 * (c * sh - s * ch))
    return eta * b**3 * f_clamped_free(b, mu, j) + g


# --------------------------------------------------------------------------- mode sets
@dataclass(frozen=True)
class ModeSet:
    """Mass-normalised mode shapes of a beam of length L.

    Attributes
    ----------
    beta : (n,) βL of each mode
    coef : (n, 4) coefficients in the bounded basis, normalised
    slope0 : (n,) r'(0) removed by the rotating-frame shift (0 when clamped)
    length : L, m
    boundary : "clamped-free" or "pinned-free" (or a description)
    """

    beta: np.ndarray
    coef: np.ndarray
    slope0: np.ndarray
    length: float
    boundary: str

    @property
    def n(self) -> int:
        return len(self.beta)

    def shape_xi(self, xi, deriv: int = 0) -> np.ndarray:
        """dᵏφ̂ᵢ/dξᵏ at ξ, shape (n, len(ξ)); dimensionless."""
        xi = np.atleast_1d(np.asarray(xi, dtype=float))
        out = np.empty((self.n, xi.size))
        for i, (b, c) in enumerate(zip(self.beta, self.coef)):
            bx = b * xi
            basis = np.array([
                np.cos(bx + deriv * math.pi / 2), np.sin(bx + deriv * math.pi / 2),
                (-1.0) ** deriv * np.exp(-bx), np.exp(bx - b),
            ])
            out[i] = b**deriv * (c @ basis)
        if deriv == 0:
            out -= np.outer(self.slope0, xi)
        elif deriv == 1:
            out -= self.slope0[:, None]
        return out

    def shape(self, x, deriv: int = 0) -> np.ndarray:
        """dᵏφᵢ/dxᵏ at x (m), shape (n, len(x)); units 1/mᵏ."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        return self.shape_xi(x / self.length, deriv) / self.length**deriv


def _null_vector(beta: float, root: End, tip: End) -> np.ndarray:
    _, _, vt = np.linalg.svd(bc_matrix(beta, root, tip))
    return vt[-1]


@lru_cache(maxsize=16)
def _gauss(n: int = 160) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [0, 1] (cached: the arrays are never written)."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def beam_modes(root: End, tip: End, n: int, length: float, rotating_frame: bool, boundary: str) -> ModeSet:
    """Mode shapes for arbitrary ends, normalised by (2.7).

    ``rotating_frame`` removes the root slope (φ = r − ξ r'(0), seed eq. 32);
    use it for modes whose root turns (pinned root), so that φ is admissible
    for the assumed-modes arm with θ as a separate coordinate.
    """
    betas = roots(root, tip, n)
    coef = np.array([_null_vector(b, root, tip) for b in betas])
    slope = np.zeros(n)
    ms = ModeSet(betas, coef, slope, length, boundary)
    if rotating_frame:
        slope = ms.shape_xi(0.0, 1)[:, 0]
        ms = ModeSet(betas, coef, slope, length, boundary)
    xg, wg = _gauss(max(160, 24 * n))
    phi = ms.shape_xi(xg)
    norm = np.sqrt((phi**2) @ wg)
    tipval = ms.shape_xi(1.0)[:, 0]
    sign = np.where(tipval < 0, -1.0, 1.0)
    scale = sign / norm
    return ModeSet(betas, coef * scale[:, None], slope * scale, length, boundary)


def arm_modes(boundary: str, n: int, length: float, mu: float, j: float, eta: float) -> ModeSet:
    """The arm's assumed-mode shapes (see module docstring).

    Parameters
    ----------
    boundary : "clamped-free" or "pinned-free"
    n : number of modes
    length : L, m
    mu, j, eta : M/(ρAL), J_p/(ρAL³), I_h/(ρAL³)
    """
    tip = End("free", mass=mu, inertia=j)
    if boundary == "clamped-free":
        return beam_modes(End("clamped"), tip, n, length, rotating_frame=False, boundary=boundary)
    if boundary == "pinned-free":
        return beam_modes(End("pinned", inertia=eta), tip, n, length, rotating_frame=True, boundary=boundary)
    raise ValueError(f"boundary {boundary!r}: must be 'clamped-free' or 'pinned-free'")


def natural_frequency_constant(beta) -> np.ndarray:
    """K in f = K√(EI/(ρAL⁴)) of the seed's table (fig. 2.3): K = β²/2π (physics-notes §3)."""
    return np.asarray(beta) ** 2 / (2 * math.pi)


#: The six classical cases of seed 000 fig. 2.3: (beam type, root end, tip end).
CLASSICAL_CASES = {
    "Cantilever": (End("clamped"), End("free")),
    "Simply supported": (End("pinned"), End("pinned")),
    "Fixed ends": (End("clamped"), End("clamped")),
    "Free ends": (End("free"), End("free")),
    "Fixed-hinged": (End("clamped"), End("pinned")),
    "Hinged-free": (End("pinned"), End("free")),
}


def classical_roots(beam_type: str, n: int = 5) -> np.ndarray:
    """βL of the first ``n`` elastic modes of a classical beam (rigid modes excluded)."""
    root, tip = CLASSICAL_CASES[beam_type]
    return roots(root, tip, n)
