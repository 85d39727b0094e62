"""Flexible-arm model: reference numbers, an independent Lagrangian, energy, convergence, kernel."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant.effects.base import ArmTruth
from plant.flexarm.kernel import advance, build_arm_plant, run_open_loop
from plant.flexarm.model import (
    arm_model, derivatives, discretize, energy, linearize, output_matrix, system_frequencies_hz,
)
from plant.flexarm.strain import deflection, q_from_strain, strain_inverse, tip_from_strain_gain
from plant.rig import load_rig, with_values

# The reference tables (physics-notes §1) are in the clamped-free basis: the file pins it here
# (the default structure is pinned-free, plant/flexarm/structure.py), so model and kernel agree.
RIG = with_values(load_rig("flexarm-default"), {"model.boundary": "clamped-free"})


@pytest.fixture(scope="module")
def m2():
    return arm_model(RIG)


def test_reference_numbers_clamped_basis(m2):
    """physics-notes §1 reference table (N = 2, clamped-free modes with M and J_p)."""
    assert m2.modes.beta == pytest.approx([1.5547685, 4.2042930], abs=1e-7)
    assert m2.J_T == pytest.approx(0.181935, abs=1e-6)
    assert m2.h == pytest.approx([0.3691454, -0.0398969], abs=1e-7)
    assert np.diag(m2.Mqq) == pytest.approx([0.7776298, 0.4410894], abs=1e-7)
    assert abs(m2.Mqq[0, 1]) < 1e-12  # exact eigenfunctions: diagonal (F4)
    assert np.diag(m2.K) == pytest.approx([132.74324, 4026.0120], rel=1e-7)
    assert m2.Nmat == pytest.approx(np.array([[0.7774174, -5.9022e-4], [-5.9022e-4, 0.4394490]]), abs=1e-7)
    assert m2.G == pytest.approx(np.array([[0.929123, 0.493621], [0.493621, 3.801107]]), abs=1e-6)
    assert m2.modes.shape(0.9)[:, 0] == pytest.approx([2.032037, 0.865731], abs=1e-6)
    assert m2.modes.shape(0.9, 1)[:, 0] == pytest.approx([3.258582, 9.056337], abs=1e-6)
    A, B = linearize(m2)
    assert B[3:, 0] == pytest.approx([323.5354, -153.5841, 29.26405], rel=1e-6)
    w = np.sort(np.abs(np.linalg.eigvals(A).imag)) / (2 * np.pi)
    assert w == pytest.approx([0, 0, 9.43043, 9.43043, 25.72302, 25.72302], abs=2e-5)
    # F3: the rigid inertia includes J_p
    assert m2.J_T == pytest.approx(RIG.hub.inertia + RIG.arm.rho_a * 0.9**3 / 3 + 0.1 * 0.81 + 2e-5)


def test_reference_numbers_pinned_basis():
    m = arm_model(RIG, boundary="pinned-free")
    assert m.modes.beta == pytest.approx([3.3097422, 5.4066109], abs=1e-7)
    assert m.h == pytest.approx([0.3832247, 0.3223153], abs=1e-7)
    assert m.Mqq == pytest.approx(np.array([[0.8653555, 0.6789194], [0.6789194, 0.5859969]]), abs=1e-7)
    assert np.diag(m.K) == pytest.approx([203.80366, 374.03535], rel=1e-7)
    assert abs(m.K[0, 1]) < 1e-9 * m.K[0, 0]
    assert system_frequencies_hz(m) == pytest.approx([9.42316, 25.14541], abs=2e-5)


def test_assumed_modes_converge_to_the_hub_free_frequencies():
    exact = np.array([9.4231636, 25.1454052, 49.5986082])  # physics-notes §1, pinned basis
    f = {n: system_frequencies_hz(arm_model(RIG, modes=n, boundary="clamped-free")) for n in range(2, 9)}
    assert f[2] == pytest.approx([9.430, 25.72], abs=5e-3)
    for n in range(3, 9):
        assert np.all(f[n][:2] <= f[n - 1][:2] + 1e-9), "Rayleigh–Ritz converges from above"
    assert f[8][:3] == pytest.approx(exact, abs=2e-4)
    assert f[3][:3] == pytest.approx([9.4236, 25.171, 49.693], abs=2e-3)
    err = [abs(f[n][0] - exact[0]) for n in range(2, 9)]
    assert err[-1] < 1e-3 * err[0]
    # the pinned-hub basis is exact for any N
    for n in (2, 4, 6):
        fp = system_frequencies_hz(arm_model(RIG, modes=n, boundary="pinned-free"))
        assert fp[:min(n, 3)] == pytest.approx(exact[:min(n, 3)], abs=2e-4)


# ----------------------------------------------------------------------------- independent Lagrangian
def _lagrangian_parts(m, rig):
    """T(z, ż) and U(z) by direct quadrature of (1.2)–(1.4) plus foreshortening — no modal constants."""
    L, rho_a, ei = m.length, m.rho_a, m.ei
    M, Jp, Ih = m.tip_mass, m.tip_inertia, m.hub_inertia
    xg, wg = np.polynomial.legendre.leggauss(120)
    x, w = 0.5 * L * (xg + 1), 0.5 * L * wg
    phi, dphi, ddphi = m.modes.shape(x), m.modes.shape(x, 1), m.modes.shape(x, 2)
    phiL, dphiL = m.modes.shape(L)[:, 0], m.modes.shape(L, 1)[:, 0]
    # s(x) = ½∫₀ˣ u'² needs u' on [0, x]: nested Gauss rule per node
    inner = [(0.5 * xi * (xg + 1), 0.5 * xi * wg) for xi in x]
    dphi_in = [m.modes.shape(p, 1) for p, _ in inner]
    dphi_all = m.modes.shape(np.linspace(0, L, 2), 1)  # noqa: F841 (touch both ends)
    xl, wl = 0.5 * L * (xg + 1), 0.5 * L * wg
    dphi_L = m.modes.shape(xl, 1)

    def T(z, zd):
        th_d, q, q_d = zd[0], z[1:], zd[1:]
        u, ud = q @ phi, q_d @ phi
        r2 = th_d**2 * (x**2 + u**2) + ud**2 + 2 * th_d * x * ud
        uL, udL, udpL = q @ phiL, q_d @ phiL, q_d @ dphiL
        r2L = th_d**2 * (L**2 + uL**2) + udL**2 + 2 * th_d * L * udL
        s = np.array([0.5 * ((q @ d) ** 2) @ wi for d, (_, wi) in zip(dphi_in, inner)])
        sL = 0.5 * ((q @ dphi_L) ** 2) @ wl
        fore = -th_d**2 * (rho_a * (x * s) @ w + M * L * sL)
        return 0.5 * Ih * th_d**2 + 0.5 * rho_a * r2 @ w + 0.5 * M * r2L + 0.5 * Jp * (th_d + udpL) ** 2 + fore

    def U(z):
        return 0.5 * ei * ((z[1:] @ ddphi) ** 2) @ w

    return T, U


def _lagrange_accel(T, U, z, zd, tau, eps=1e-5):
    """z̈ from d/dt ∂T/∂ż − ∂T/∂z + ∂U/∂z = [τ, 0…] by central differences."""
    n = len(z)
    E = np.eye(n)

    def grad(f, v):
        return np.array([(f(v + eps * E[i]) - f(v - eps * E[i])) / (2 * eps) for i in range(n)])

    def Mmat(zz):  # T is quadratic in ż: its Hessian in ż is exact with any step
        return np.array([[(T(zz, E[i] + E[j]) - T(zz, E[i]) - T(zz, E[j]) + T(zz, 0 * E[0])) for j in range(n)]
                         for i in range(n)])

    M = Mmat(z)
    dMdz = [(Mmat(z + eps * E[k]) - Mmat(z - eps * E[k])) / (2 * eps) for k in range(n)]
    Mdot = sum(dMdz[k] * zd[k] for k in range(n))
    dTdz = grad(lambda v: T(v, zd), z)
    dUdz = grad(U, z)
    rhs = np.zeros(n)
    rhs[0] = tau
    return np.linalg.solve(M, rhs - Mdot @ zd + dTdz - dUdz), M


def test_equations_of_motion_equal_an_independent_lagrangian(m2):
    T, U = _lagrangian_parts(m2, RIG)
    rng = np.random.default_rng(1)
    for _ in range(5):
        z = np.array([rng.uniform(-1, 1), *rng.uniform(-0.01, 0.01, 2)])
        zd = np.array([rng.uniform(-5, 5), *rng.uniform(-0.2, 0.2, 2)])
        tau = rng.uniform(-1, 1)
        acc, M = _lagrange_accel(T, U, z, zd, tau)
        ours = derivatives(np.concatenate([z, zd]), tau, m2)[3:]
        assert ours == pytest.approx(acc, rel=1e-6, abs=1e-6 * np.abs(acc).max())
        assert M[0, 0] == pytest.approx(m2.J_T + z[1:] @ m2.NG @ z[1:], rel=1e-9)


def test_energy_is_conserved_by_the_kernel(m2):
    """No input, no damping, 10 s at 1 kHz: relative drift ≤ 1e-6 (nonlinear model)."""
    p = build_arm_plant(RIG)
    x = p.initial_state(theta_dot=3.0, q=[0.01, -0.002], q_dot=[0.05, 0.0])
    E0 = energy(x[:6], m2)
    n = 10_000
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(x, np.zeros(n), p.params, p.workspace(), Y, X)
    E = np.array([energy(s[:6], m2) for s in X[::50]])
    assert np.abs(E - E0).max() / E0 < 1e-6


def test_power_balance_with_input(m2):
    """dE/dt = τθ̇: E(t) − E(0) = ∫τθ̇ dt."""
    p = build_arm_plant(RIG)
    h, n = 1e-3, 3000
    t = np.arange(n) * h
    U = 0.5 * np.sin(7 * t)
    x = p.initial_state()
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(x, U, p.params, p.workspace(), Y, X)
    E = np.array([energy(s[:6], m2) for s in X])
    # ZOH: τ is constant over each sample, so ∫τθ̇ = Σ τ_k (θ_{k+1} − θ_k) exactly
    work = np.cumsum(U[:-1] * np.diff(X[:, 0]))
    assert np.abs(E[1:] - E[0] - work).max() < 1e-6 * max(E.max(), 1e-3)


def test_kernel_matches_an_adaptive_solver_on_the_reference_equations(m2):
    """1 s of a chirp through both flexible modes: the Lawson–RK4 kernel vs DOP853 on (1.7)–(1.8)."""
    p = build_arm_plant(RIG)
    h, n = 1e-3, 1000
    t = np.arange(n) * h
    U = 0.6 * np.sin(2 * np.pi * (1 + 15 * t) * t)
    X, Y = np.zeros((n, p.n_aug)), np.zeros((n, p.n_outputs))
    run_open_loop(p.initial_state(theta_dot=1.0), U, p.params, p.workspace(), Y, X)
    xs = np.array([0, 0, 0, 1.0, 0, 0])
    ref = [xs]
    for k in range(n - 1):
        sol = solve_ivp(lambda tt, xx: derivatives(xx, U[k], m2), (0, h), xs, method="DOP853",
                        rtol=1e-12, atol=1e-14)
        xs = sol.y[:, -1]
        ref.append(xs)
    ref = np.array(ref)
    assert np.abs(X[:, 0] - ref[:, 0]).max() < 1e-6
    assert np.abs(X[:, 1:3] - ref[:, 1:3]).max() < 2e-5 * np.abs(ref[:, 1:3]).max()
    # fourth order in the nonlinear remainder: halving the step divides the error by ~16
    p2 = build_arm_plant(RIG, h=h / 2)
    X2, Y2 = np.zeros((2 * n, p2.n_aug)), np.zeros((2 * n, p2.n_outputs))
    run_open_loop(p2.initial_state(theta_dot=1.0), np.repeat(U, 2), p2.params, p2.workspace(), Y2, X2)
    e1 = np.abs(X[:, 0] - ref[:, 0]).max()
    e2 = np.abs(X2[::2, 0] - ref[:, 0]).max()
    assert 8.0 < e1 / e2 < 32.0


def test_linear_part_is_exact():
    """With the nonlinear terms off, the kernel is the exact ZOH discretisation x⁺ = A_d x + B_d u."""
    p = build_arm_plant(RIG, ArmTruth(nonlinear=False))
    A, B = linearize(p.model)
    Ad, Bd = discretize(A, B, 1e-3)
    rng = np.random.default_rng(0)
    U = rng.uniform(-1, 1, 500)
    x = p.initial_state(theta_dot=0.3, q=[1e-3, 0])
    xr = x[:6].copy()
    wk = p.workspace()
    for u in U:
        advance(x, u, p.params, wk)
        xr = Ad @ xr + Bd[:, 0] * u
    assert np.abs(x[:6] - xr).max() < 1e-12 * max(1.0, np.abs(xr).max())


def test_linear_model_matches_the_nonlinear_one_for_small_motions():
    lin = build_arm_plant(RIG, ArmTruth(nonlinear=False))
    nl = build_arm_plant(RIG)
    t = np.arange(3000) * 1e-3
    U = 0.02 * np.sin(2 * np.pi * 3 * t) * (t < 1.0)
    out = []
    for p in (lin, nl):
        X, Y = np.zeros((3000, p.n_aug)), np.zeros((3000, p.n_outputs))
        run_open_loop(p.initial_state(), U, p.params, p.workspace(), Y, X)
        out.append(Y)
    scale = np.abs(out[0]).max(axis=0)
    assert np.all(np.abs(out[0] - out[1]).max(axis=0) < 1e-3 * scale)


# ----------------------------------------------------------------------------- strain gauges
def test_strain_matrix_and_least_squares(m2):
    """physics-notes §4: C_ε, cond 5.25, C⁺, and tip-from-strain gains."""
    C_ref = np.array([[0.011374, -0.053733], [0.008181, 0.008679], [0.004397, 0.048936]])
    assert m2.C_eps == pytest.approx(C_ref, abs=2e-6)
    inv = strain_inverse(m2.C_eps)
    assert inv.cond == pytest.approx(5.25, abs=0.01)
    assert inv.cond_scaled == pytest.approx(1.37, abs=0.01)
    assert inv.pinv == pytest.approx(np.array([[41.4185, 44.4442, 37.5970], [-7.5173, 4.3162, 11.4152]]), abs=2e-3)
    assert np.sqrt(np.diag(inv.cov_unit)) == pytest.approx([71.4, 14.3], abs=0.1)
    assert tip_from_strain_gain(m2, inv) == pytest.approx([77.66, 94.05, 86.28], abs=0.02)
    q = np.array([3e-3, -4e-4])
    assert q_from_strain(m2.C_eps @ q, inv) == pytest.approx(q, rel=1e-12)
    # a third mode leaks and leaves a residual along [0.354, −0.774, 0.525]
    m3 = arm_model(RIG, modes=3)
    c3 = m3.C_eps[:, 2]
    assert inv.pinv @ c3 == pytest.approx([0.2835, -1.2289], abs=2e-4)
    r = inv.residual @ c3
    assert np.abs(r / np.linalg.norm(r)) == pytest.approx(np.abs([0.354, -0.774, 0.525]), abs=2e-3)
    assert strain_inverse(m3.C_eps).cond == pytest.approx(12.6, abs=0.05)


def test_deflection_along_the_beam(m2):
    q = np.array([2e-3, 1e-4])
    x = np.linspace(0, 0.9, 10)
    u = deflection(m2, x, q)
    assert u[0] == pytest.approx(0, abs=1e-15)
    assert u[-1] == pytest.approx(m2.modes.shape(0.9)[:, 0] @ q)
    C = output_matrix(m2)
    assert C.shape == (5, 6) and C[0, 0] == 1 and C[1, 3] == 1
