"""SCARA numba kernel: agreement with (5.3), energy, friction, end stops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant.errors import InputError
from plant.rig import load_rig
from plant.scara.dynamics import energy, forward_dynamics, scara_params
from plant.scara.kernel import N_PARAMS, STOP_OMEGA, default_substeps, pack_params, simulate, step

RIG = load_rig("chula2-default")
SP = scara_params(RIG)
H = 1e-3
NSUB = default_substeps(RIG, H)
WEIGHT = SP.m3 * SP.gravity
STROKE = RIG.link3.stroke


def const_input(u, n):
    return np.tile(np.asarray(u, dtype=float), (n, 1))


def energies(X, sp=SP):
    return np.array([energy(x[:3], x[3:], sp) for x in X])


def test_pack_params_layout():
    p = pack_params(RIG, payload=0.5, viscous=(0.1, 0.2, 0.3), coulomb=(1.0, 2.0, 3.0))
    assert p.shape == (N_PARAMS,) and p.dtype == np.float64
    sp = scara_params(RIG, 0.5)
    assert np.allclose(p[:5], (sp.A, sp.B, sp.C, 2.5, 9.81))
    assert np.allclose(p[5:8], (0.1, 0.2, 0.3)) and np.allclose(p[8:11], (1.0, 2.0, 3.0))
    assert np.allclose(p[11:14], (-2.356, -1.571, 0.0)) and np.allclose(p[14:17], (2.356, 1.571, STROKE))
    assert np.all(p[17:23] > 0)
    with pytest.raises(InputError, match="viscous"):
        pack_params(RIG, viscous=(1.0, -1.0, 0.0))
    with pytest.raises(InputError, match="coulomb"):
        pack_params(RIG, coulomb=(1.0, 2.0))


def test_default_substeps_bounds_omega_h():
    p = pack_params(RIG)
    assert STOP_OMEGA * H / NSUB <= 0.3
    # d3 stop alone: ω = √(k₃/m₃).
    assert math.sqrt(p[19] / p[3]) == pytest.approx(STOP_OMEGA)
    assert default_substeps(RIG, 2 * H) >= 2 * NSUB - 1
    with pytest.raises(InputError):
        default_substeps(RIG, 0.0)


def test_kernel_matches_forward_dynamics():
    x0 = np.array([0.2, 0.5, 0.25, 0.8, -0.6, 0.1])
    u = np.array([4.0, -1.5, WEIGHT + 2.0])
    n = 300
    X = simulate(pack_params(RIG), x0, const_input(u, n), H, NSUB)

    def f(t, x):
        return np.concatenate([x[3:], forward_dynamics(x[:3], x[3:], u, SP)])

    ref = solve_ivp(f, (0, n * H), x0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=[n * H]).y[:, -1]
    assert np.max(np.abs(X[-1] - ref)) < 1e-9


def test_step_in_place_and_simulate_agree():
    p = pack_params(RIG, viscous=(0.5, 0.5, 1.0), coulomb=(1.0, 0.5, 2.0))
    x = np.array([0.1, -0.2, 0.3, 0.4, 0.5, -0.1])
    U = np.array([[2.0, 1.0, 25.0], [-3.0, 0.5, 10.0], [0.0, 0.0, 0.0]])
    X = simulate(p, x, U, H, NSUB)
    assert X.shape == (4, 6) and np.array_equal(X[0], x)
    y = x.copy()
    for k in range(3):
        step(p, y, U[k], H, NSUB, y)
        assert np.array_equal(y, X[k + 1])


def test_halving_the_substep_changes_little():
    p = pack_params(RIG, viscous=(0.2, 0.1, 0.5))
    x0 = np.array([0.0, 0.3, 0.2, 1.0, -0.5, 0.2])
    U = const_input((5.0, -2.0, WEIGHT), 500)
    assert np.max(np.abs(simulate(p, x0, U, H, NSUB) - simulate(p, x0, U, H, 2 * NSUB))) < 1e-10


def test_free_motion_conserves_energy_over_10_s():
    x0 = np.array([-1.0, 0.5, 0.25, 0.3, -0.4, 0.0])
    X = simulate(pack_params(RIG), x0, const_input((0.0, 0.0, WEIGHT), 10_000), H, NSUB)
    lim = RIG.limits
    # The motion stays off the stops, so the check is of (5.3) and RK4 alone.
    assert lim.theta1[0] < X[:, 0].min() and X[:, 0].max() < lim.theta1[1]
    assert lim.theta2[0] < X[:, 1].min() and X[:, 1].max() < lim.theta2[1]
    E = energies(X)
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-6
    kinetic0 = E[0] - WEIGHT * x0[2]
    assert np.max(np.abs(E - E[0])) / kinetic0 < 1e-6


def test_viscous_friction_never_increases_energy():
    x0 = np.array([-1.0, 0.5, 0.25, 0.3, -0.4, 0.05])
    p = pack_params(RIG, viscous=(0.5, 0.3, 2.0))
    u = np.array([0.0, 0.0, WEIGHT])
    X = simulate(p, x0, const_input(u, 3000), H, NSUB)
    # Energy net of the (constant) input's work u·(q − q0): it may only fall.
    E = energies(X) - (X[:, :3] - x0[:3]) @ u
    assert np.all(np.diff(E) <= 1e-12 * E[0])
    assert E[-1] < E[0] - 0.1


def test_coulomb_sticks_below_and_slips_above_the_friction_torque():
    p = pack_params(RIG, coulomb=(5.0, 0.0, 0.0))
    x0 = np.array([0.0, 0.5, 0.25, 0.0, 0.0, 0.0])
    stuck = simulate(p, x0, const_input((3.0, 0.0, WEIGHT), 1000), H, NSUB)
    assert np.all(stuck[:, 3] == 0.0)
    assert np.max(np.abs(stuck[:, 0] - x0[0])) < 1e-12
    # Joint 2 (frictionless, unloaded) stays put too, up to the O(h_s²) splitting error.
    assert np.max(np.abs(stuck[:, 1:3] - x0[1:3])) < 1e-8
    moving = simulate(p, x0, const_input((7.0, 0.0, WEIGHT), 1000), H, NSUB)
    assert moving[-1, 3] > 0.05 and moving[-1, 0] > 0.01


def test_coulomb_two_coupled_joints_stick_together():
    p = pack_params(RIG, coulomb=(5.0, 3.0, 0.0))
    x0 = np.array([0.0, 0.5, 0.25, 0.0, 0.0, 0.0])
    X = simulate(p, x0, const_input((4.0, -2.5, WEIGHT), 1000), H, NSUB)
    assert np.all(X[:, 3] == 0.0) and np.all(X[:, 4] == 0.0)


def test_coulomb_quill_stick_slip():
    # T3 > m3 g: the unpowered quill hangs on its friction.
    X = simulate(pack_params(RIG, coulomb=(0, 0, 25.0)), np.array([0, 0, 0.3, 0, 0, 0.0]),
                 const_input((0, 0, 0), 500), H, NSUB)
    assert np.all(X[:, 5] == 0.0)
    # Sliding up against T3 = 5 N with gravity balanced: decelerates at T3/m3, then stops dead.
    X = simulate(pack_params(RIG, coulomb=(0, 0, 5.0)), np.array([0, 0, 0.1, 0, 0, 0.5]),
                 const_input((0, 0, WEIGHT), 500), H, NSUB)
    t_stop = 0.5 / (5.0 / SP.m3)
    k = int(t_stop / H)
    assert np.all(X[k + 2:, 5] == 0.0) and np.all(X[: k - 1, 5] > 0.0)
    assert X[-1, 2] == pytest.approx(0.1 + 0.5**2 / (2 * 5.0 / SP.m3), abs=1e-4)


@pytest.mark.parametrize("d3_start", [STROKE, 0.25, 0.0])
def test_end_stop_catches_the_falling_quill(d3_start):
    X = simulate(pack_params(RIG), np.array([0.0, 0.3, d3_start, 0.0, 0.0, 0.0]),
                 const_input((0.0, 0.0, 0.0), 1500), H, NSUB)
    assert -1e-3 <= X[:, 2].min() and X[:, 2].max() <= STROKE + 1e-3
    assert X[-1, 2] == pytest.approx(0.0, abs=1e-4) and abs(X[-1, 5]) < 1e-6


def test_end_stops_hold_the_revolute_joints_at_full_torque():
    lim = RIG.limits
    X = simulate(pack_params(RIG), np.zeros(6), const_input((lim.tau1, -lim.tau2, WEIGHT), 2000), H, NSUB)
    assert lim.theta1[0] - 0.01 <= X[:, 0].min() and X[:, 0].max() <= lim.theta1[1] + 0.01
    assert lim.theta2[0] - 0.01 <= X[:, 1].min() and X[:, 1].max() <= lim.theta2[1] + 0.01
