"""Beam modes: roots against closed forms, an independent FE model and the seed's K table."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import eigh

from plant.flexarm.modes import (
    CLASSICAL_CASES, End, arm_modes, classical_roots, f_clamped_free, f_pinned_hub,
    natural_frequency_constant, roots,
)
from plant.flexarm.model import arm_model, nondimensional
from plant.rig import load_rig, with_values

DATA = Path(__file__).resolve().parents[2] / "data" / "thesis"
RIG_MU, RIG_J, RIG_ETA = 0.274348, 6.7740e-5, 0.0084675


# ----------------------------------------------------------------------------- independent FE
def fe_betas(root: str, mu: float, j: float, eta: float, n_el: int = 80, n: int = 10) -> np.ndarray:
    """βL from a Hermite-cubic FE beam on [0, 1] with EI = ρA = 1 (so λ = β⁴)."""
    h = 1.0 / n_el
    k = np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                  [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]) / h**3
    m = np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                  [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]) * h / 420
    nd = 2 * (n_el + 1)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += k
        M[s, s] += m
    M[-2, -2] += mu     # tip point mass
    M[-1, -1] += j      # tip rotary inertia
    if root == "clamped":
        keep = np.arange(2, nd)
    else:               # pinned with hub inertia on the root rotation
        M[1, 1] += eta
        keep = np.arange(1, nd)
    lam = eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    lam = lam[lam > 1e-3]  # drop the pinned beam's rigid rotation (λ = 0 up to rounding)
    return lam[:n] ** 0.25


def test_clamped_free_without_tip_mass():
    b = roots(End("clamped"), End("free"), 4)
    assert b == pytest.approx([1.875104, 4.694091, 7.854757, 10.995541], abs=5e-6)
    assert np.round(b, 4).tolist() == [1.8751, 4.6941, 7.8548, 10.9955]


def test_default_rig_clamped_frequencies():
    rig = load_rig("flexarm-default")
    f = arm_model(rig, modes=3, boundary="clamped-free").clamped_frequencies_hz()
    assert f == pytest.approx([2.08, 15.2, 45.2], abs=0.01)
    assert f == pytest.approx([2.0794, 15.205, 45.204], rel=1e-4)  # physics-notes §2 table
    # spec: without the tip body 3.03, 18.95, 53.07 Hz
    bare = with_values(rig, {"tip.mass": 0.0, "tip.inertia": 0.0})
    assert arm_model(bare, modes=3, boundary="clamped-free").clamped_frequencies_hz() == pytest.approx(
        [3.03, 18.95, 53.07], abs=0.01)


def test_rig_roots_match_physics_notes():
    mu, j, eta = nondimensional(load_rig("flexarm-default"))
    assert (mu, j, eta) == pytest.approx((RIG_MU, RIG_J, RIG_ETA), rel=1e-5)
    cf = roots(End("clamped"), End("free", mu, j), 4)
    assert cf == pytest.approx([1.554769, 4.204293, 7.249131, 10.309358], abs=2e-6)
    pf = roots(End("pinned", inertia=eta), End("free", mu, j), 4)
    assert pf == pytest.approx([3.309742, 5.406611, 7.593300, 10.422325], abs=2e-6)
    assert roots(End("pinned"), End("free"), 4) == pytest.approx([3.926602, 7.068583, 10.210176, 13.351769], abs=2e-6)


@settings(max_examples=40, deadline=None)
@given(mu=st.floats(0.0, 5.0), j=st.floats(0.0, 0.05), eta=st.floats(1e-3, 20.0),
       pinned=st.booleans())
def test_roots_never_miss_or_duplicate_up_to_mode_10(mu, j, eta, pinned):
    root = End("pinned", inertia=eta) if pinned else End("clamped")
    b = roots(root, End("free", mu, j), 10)
    assert np.all(np.diff(b) > 0.5), "roots must be distinct and ordered"
    # each root zeroes the closed form (2.3)/(2.4), scaled to O(1)
    if pinned:
        scale = np.cosh(b) * (1 + eta * b**3) * (1 + mu * b) * (1 + j * b**3)
        assert np.all(np.abs(f_pinned_hub(b, eta, mu, j) / scale) < 1e-9)
    else:
        scale = np.cosh(b) * (1 + mu * b) * (1 + j * b**3)
        assert np.all(np.abs(f_clamped_free(b, mu, j) / scale) < 1e-9)
    # and matches an independent FE model root for root: none missed, none extra
    fe = fe_betas("pinned" if pinned else "clamped", mu, j, eta)
    assert b == pytest.approx(fe, rel=2e-4)


def test_closed_forms_have_no_roots_between_found_ones():
    """Sign changes of (2.3) on a fine grid = the roots found (counts agree up to mode 10)."""
    b = roots(End("clamped"), End("free", RIG_MU, RIG_J), 10)
    grid = np.linspace(0.05, b[-1] + 0.5 * (b[-1] - b[-2]), 200_000)
    f = f_clamped_free(grid, RIG_MU, RIG_J) / np.cosh(grid)
    assert int(np.sum(np.sign(f[:-1]) != np.sign(f[1:]))) == 10


def test_k_table_of_seed_000():
    """Seed 000 fig. 2.3 reproduced to its printed digits; the one wrong entry is named."""
    rows = list(csv.DictReader(open(DATA / "natural_frequency_constants_K.csv")))
    assert len(rows) == 30
    wrong = []
    for beam_type in CLASSICAL_CASES:
        printed = [float(r["K_seed"]) for r in rows if r["beam_type"] == beam_type]
        k = natural_frequency_constant(classical_roots(beam_type, 5))
        for mode, (kp, kc) in enumerate(zip(printed, k), start=1):
            if round(kc, 2) != kp:
                wrong.append((beam_type, mode, kp, round(kc, 2)))
    # physics-notes §3 / §6 F18: "Fixed ends", mode I is 3.56 (β = 4.730041), the seed prints 3.55
    assert wrong == [("Fixed ends", 1, 3.55, 3.56)]


def test_k_table_pairs_share_roots():
    assert classical_roots("Fixed ends") == pytest.approx(classical_roots("Free ends"), abs=1e-9)
    assert classical_roots("Fixed-hinged") == pytest.approx(classical_roots("Hinged-free"), abs=1e-9)
    assert classical_roots("Simply supported") == pytest.approx(np.pi * np.arange(1, 6), abs=1e-10)


@pytest.mark.parametrize("boundary", ["clamped-free", "pinned-free"])
def test_mode_shapes_satisfy_the_beam_equation_and_bcs(boundary):
    ms = arm_modes(boundary, 6, 0.9, RIG_MU, RIG_J, RIG_ETA)
    xi = np.linspace(0.05, 0.95, 7)
    # φ'''' = β⁴ (φ + shift): the rotating-frame shift ξ·r'(0) has zero 4th derivative
    d4 = ms.shape_xi(xi, 4)
    r = ms.shape_xi(xi, 0) + np.outer(ms.slope0, xi)
    assert np.allclose(d4, (ms.beta**4)[:, None] * r, rtol=1e-9, atol=1e-9 * np.abs(d4).max())
    # admissible for the arm: φ(0) = φ'(0) = 0
    assert np.allclose(ms.shape_xi(0.0, 0), 0, atol=1e-12)
    assert np.allclose(ms.shape_xi(0.0, 1), 0, atol=1e-11)
    # tip: r'' = jβ⁴ r', r''' = −μβ⁴ r (physics-notes §2)
    b4 = ms.beta**4
    r1 = ms.shape_xi(1.0, 0)[:, 0] + ms.slope0
    r1p = ms.shape_xi(1.0, 1)[:, 0] + ms.slope0
    assert np.allclose(ms.shape_xi(1.0, 2)[:, 0], RIG_J * b4 * r1p, rtol=1e-8, atol=1e-8)
    assert np.allclose(ms.shape_xi(1.0, 3)[:, 0], -RIG_MU * b4 * r1, rtol=1e-8, atol=1e-8 * b4.max())
    if boundary == "pinned-free":  # hub: r''(0) = −ηβ⁴ r'(0)
        r0p = ms.shape_xi(0.0, 1)[:, 0] + ms.slope0
        assert np.allclose(ms.shape_xi(0.0, 2)[:, 0], -RIG_ETA * b4 * r0p, rtol=1e-8)


def test_derivatives_match_finite_differences():
    ms = arm_modes("clamped-free", 4, 0.9, RIG_MU, RIG_J, RIG_ETA)
    x = np.linspace(0.1, 0.8, 5)
    dx = 1e-5
    for k in range(3):
        fd = (ms.shape(x + dx, k) - ms.shape(x - dx, k)) / (2 * dx)
        assert np.allclose(ms.shape(x, k + 1), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_normalisation_and_orthogonality_with_the_tip_body():
    """(2.7) ∫φ̂² dξ = 1; orthogonal in the full mass operator, not the beam alone."""
    L, rho_a = 0.9, 0.405
    M, Jp = RIG_MU * rho_a * L, RIG_J * rho_a * L**3
    ms = arm_modes("clamped-free", 4, L, RIG_MU, RIG_J, RIG_ETA)
    xg, wg = np.polynomial.legendre.leggauss(200)
    xi = 0.5 * (xg + 1)
    w = 0.5 * wg
    phi = ms.shape_xi(xi)
    assert np.allclose(phi**2 @ w, 1.0, atol=1e-12)
    full = rho_a * L * (phi * w) @ phi.T + M * np.outer(ms.shape(L)[:, 0], ms.shape(L)[:, 0]) \
        + Jp * np.outer(ms.shape(L, 1)[:, 0], ms.shape(L, 1)[:, 0])
    off = full - np.diag(np.diag(full))
    assert np.abs(off).max() < 1e-10 * np.abs(full).max()
    beam_only = rho_a * L * (phi * w) @ phi.T
    assert abs(beam_only[0, 1]) > 1e-3  # physics-notes §6 F4: not orthogonal without the tip
    assert np.all(ms.shape(L)[:, 0] > 0)  # sign convention


def test_high_modes_are_numerically_clean():
    """Mode 10 (β ≈ 28–32) stays bounded and orthonormal: the bounded basis avoids cancellation."""
    ms = arm_modes("clamped-free", 10, 1.0, 0.0, 0.0, 0.0)
    xi = np.linspace(0, 1, 2001)
    phi = ms.shape_xi(xi)
    assert np.abs(phi).max() < 2.5
    assert phi[:, -1] == pytest.approx(2.0 * np.ones(10), abs=1e-9)  # cantilever: φ̂(1) = 2
    assert math.isclose(ms.beta[-1], (10 - 0.5) * math.pi, rel_tol=1e-8)
