"""SCARA dynamics: Lagrange (5.3) against the notes and against Newton–Euler (physics-notes.md §5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.errors import InputError
from plant.rig import load_rig
from plant.scara.dynamics import (bias, coriolis_matrix, energy, forward_dynamics, gravity, inverse_dynamics,
                                  mass_matrix, scara_params)
from plant.scara.newton_euler import rne

RIG = load_rig("chula2-default")
P0 = scara_params(RIG)
EXAMPLE = ((0.3, 1.0, 0.2), (2.0, -1.0, 0.1), (0.0, 0.0, 0.0))


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(-math.pi, math.pi, 3), rng.uniform(-3, 3, 3), rng.uniform(-5, 5, 3)


def test_lumped_constants_match_the_notes():
    assert (P0.A, P0.B, P0.C) == pytest.approx((9.637, 2.520, 1.3333), abs=1e-4)
    assert P0.m3 == 2.0 and P0.gravity == 9.81
    # Without m3, as in the seed (§6 S6): 8.657, 1.960, 1.0133.
    bare = dataclasses.replace(RIG, link3=dataclasses.replace(RIG.link3, mass=0.0))
    p = scara_params(bare)
    assert (p.A, p.B, p.C) == pytest.approx((8.657, 1.960, 1.0133), abs=1e-4)


def test_payload_adds_to_m3_everywhere():
    p = scara_params(RIG, payload=1.5)
    l1, l2 = RIG.link1.length, RIG.link2.length
    assert p.m3 == 3.5 and p.payload == 1.5
    assert p.A - P0.A == pytest.approx(1.5 * l1**2)
    assert p.B - P0.B == pytest.approx(1.5 * l1 * l2)
    assert p.C - P0.C == pytest.approx(1.5 * l2**2)
    assert gravity((0, 0, 0), p)[2] == pytest.approx(3.5 * 9.81)
    with pytest.raises(InputError):
        scara_params(RIG, payload=-1.0)


def test_example_torque_from_the_notes():
    tau = (6.3615, 8.4820, 19.62)
    assert inverse_dynamics(*EXAMPLE, P0) == pytest.approx(tau, abs=1e-4)
    assert rne(RIG, *EXAMPLE) == pytest.approx(tau, abs=1e-4)


@pytest.mark.parametrize("payload", [0.0, 1.5])
def test_lagrange_equals_newton_euler_on_200_states(payload):
    p = scara_params(RIG, payload)
    err = max(np.max(np.abs(inverse_dynamics(q, qd, qdd, p) - rne(RIG, q, qd, qdd, payload=payload)))
              for q, qd, qdd in random_states(200, seed=2 + int(payload)))
    assert err < 1e-9


def test_newton_euler_gravity_argument():
    q, qd, qdd = EXAMPLE
    assert rne(RIG, q, qd, qdd, gravity=0.0)[2] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(rne(RIG, q, qd, qdd, gravity=(0.0, 0.0, -9.81)), rne(RIG, q, qd, qdd))
    # A tilted base (gravity with an x part) loads the revolute joints too.
    assert abs(rne(RIG, q, qd, qdd, gravity=(1.0, 0.0, -9.81))[0]) > 1.0


@settings(max_examples=100, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.0, 5.0))
def test_mass_matrix_symmetric_positive_definite(t2, payload):
    D = mass_matrix((0.0, t2, 0.0), scara_params(RIG, payload))
    assert np.array_equal(D, D.T)
    assert np.min(np.linalg.eigvalsh(D)) > 0.0


@settings(max_examples=100, deadline=None)
@given(st.tuples(*[st.floats(-3, 3)] * 3), st.tuples(*[st.floats(-3, 3)] * 3))
def test_ddot_minus_2c_is_skew(q, qd):
    q, qd = np.array(q), np.array(qd)
    eps = 1e-6
    Ddot = (mass_matrix(q + eps * qd, P0) - mass_matrix(q - eps * qd, P0)) / (2 * eps)
    Cm = coriolis_matrix(q, qd, P0)
    N = Ddot - 2.0 * Cm
    assert np.allclose(N + N.T, 0.0, atol=1e-7)
    assert np.allclose(Cm @ qd, bias(q, qd, P0), atol=1e-12)
    # The power identity q̇ᵀ(½Ḋ q̇ − h) = 0: the Coriolis forces do no work.
    assert qd @ (0.5 * Ddot @ qd - bias(q, qd, P0)) == pytest.approx(0.0, abs=1e-6)


def test_forward_dynamics_inverts_inverse_dynamics():
    for q, qd, qdd in random_states(20, seed=7):
        tau = inverse_dynamics(q, qd, qdd, P0)
        assert np.allclose(forward_dynamics(q, qd, tau, P0), qdd, atol=1e-10)


def test_energy_rate_is_input_power():
    # dE/dt = q̇ᵀτ along the exact motion: check with one tiny central step.
    q, qd, tau = np.array([0.3, 0.7, 0.2]), np.array([0.5, -0.2, 0.1]), np.array([3.0, -1.0, 25.0])
    qdd = forward_dynamics(q, qd, tau, P0)
    dt = 1e-6
    e_plus = energy(q + dt * qd + 0.5 * dt**2 * qdd, qd + dt * qdd, P0)
    e_minus = energy(q - dt * qd + 0.5 * dt**2 * qdd, qd - dt * qdd, P0)
    assert (e_plus - e_minus) / (2 * dt) == pytest.approx(qd @ tau, rel=1e-6)
