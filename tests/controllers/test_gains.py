"""Gains and weights: refused with a message, previous gains in force; changes without a bump."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers import GainError, make_controller
from controllers.base import matrix, symmetric_psd
from plant.errors import InputError
from plant.rig import load_rig, with_values

# physics-notes §4 and §7's reference numbers (gains, observer, strain covariance) are over the clamped-free
# modal states: the file pins that mode set (the default structure is pinned-free, plant/flexarm/structure.py)
ARM = with_values(load_rig("flexarm-default"), {"model.boundary": "clamped-free"})
SCARA = load_rig("chula2-default")
Y = np.array([0.1, 0.2, 1e-5, 2e-5, -1e-5])


def _steps(ctl, n=50, sp=0.3):
    return [ctl.step(Y, np.array([sp])) for _ in range(n)]


@pytest.fixture(scope="module")
def lqr():
    return make_controller("lqr", ARM)


# ---------------------------------------------------------------- refusals leave the old gains
@pytest.mark.parametrize("gains, field, words", [
    ({"K": [[1.0, 2.0, 3.0]]}, "gains.K", "wrong shape (1, 3); expected (1, 6)"),
    ({"K": [[1.0, 2.0, math.nan, 0, 0, 0]]}, "gains.K", "is nan"),
    ({"K": "fast"}, "gains.K", "must be numbers"),
    ({"L": np.eye(6).tolist()}, "gains.L", "expected (6, 4)"),
    ({"Kp": [1.0]}, "gains.Kp", "unknown key"),
    ({"L": np.zeros((6, 4)).tolist(), "M": np.zeros((6, 4)).tolist()}, "gains", "L (predictor form) or M"),
])
def test_bad_gains_are_refused_with_a_message_and_the_old_gains_stay(lqr, gains, field, words):
    before = json.dumps(lqr.gains())
    u_before = _steps(make_controller("lqr", ARM))
    with pytest.raises(GainError) as exc:
        lqr.with_gains(gains)
    assert exc.value.field == field and words in str(exc.value)
    assert isinstance(exc.value, InputError)
    assert json.dumps(lqr.gains()) == before
    fresh = make_controller("lqr", ARM)
    assert _steps(fresh) == u_before


def test_unstable_gains_are_refused_naming_the_largest_eigenvalue_unless_forced(lqr):
    K = np.array(lqr.gains()["K"])
    bad = (-K).tolist()      # positive feedback
    with pytest.raises(GainError) as exc:
        lqr.with_gains({"K": bad})
    msg = str(exc.value)
    assert "unstable" in msg and "largest closed-loop eigenvalue magnitude" in msg and "force" in msg
    rho = float(msg.split("magnitude ")[1].split(" ")[0])
    assert rho > 1.0
    assert lqr.gains()["K"] == K.tolist()
    forced = lqr.with_gains({"K": bad}, force=True)
    assert forced.gains()["forced"] is True and forced.gains()["max_eigenvalue_magnitude"] == pytest.approx(rho)
    assert lqr.gains()["forced"] is False


def test_a_zero_observer_gain_is_refused_the_arm_is_not_asymptotically_stable_open_loop(lqr):
    with pytest.raises(GainError, match="magnitude 1"):
        lqr.with_gains({"L": np.zeros((6, 4)).tolist()})


def test_gains_set_directly_take_effect_and_the_old_object_is_untouched(lqr):
    K = np.array(lqr.gains()["K"]) * 0.8
    new = lqr.with_gains({"K": K.tolist()})
    assert new is not lqr and new.gains()["K"] == K.tolist()
    assert new.gains()["set_directly"] == ["K"]
    assert np.allclose(new.gains()["L"], lqr.gains()["L"])          # L kept
    # the thesis's own K and L come in the same format (predictor-form L, 6×4), but they were
    # designed for another arm: on ours both are refused as unstable (docs/controllers.md)
    import csv

    from plant.thesis import data_dir

    def table(name):
        with open(data_dir() / name, newline="", encoding="utf-8") as f:
            return [[float(v) for v in row[1:]] for row in list(csv.reader(f))[1:]]

    for key, name, rho in (("L", "observer_L_gain.csv", 1.286), ("K", "lqr_K_controller_gain.csv", 14.32)):
        with pytest.raises(GainError, match=rf"magnitude {rho}"):
            lqr.with_gains({key: table(name)})
        forced = lqr.with_gains({key: table(name)}, force=True)
        np.testing.assert_allclose(forced.gains()[key], table(name), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("weights, field, words", [
    ({"R": 0.0}, "weights.R", "positive definite"),
    ({"R": -2.0}, "weights.R", "positive definite"),
    ({"Q": np.diag([1.0, -1, 1, 1, 1, 1]).tolist()}, "weights.Q", "positive semidefinite"),
    ({"Q": [[0, 1, 0, 0, 0, 0]] + [[0] * 6] * 5}, "weights.Q", "symmetric"),
    ({"Q": [1, 1, 1]}, "weights.Q", "expected (6, 6) (or its diagonal, 6 numbers)"),
    ({"preset": "fast"}, "weights.preset", "armlab, seed"),
    ({"Q": np.zeros((6, 6)).tolist()}, "weights.Q", "no stabilising solution"),
])
def test_bad_weights_are_refused(lqr, weights, field, words):
    with pytest.raises(GainError) as exc:
        lqr.with_weights(weights)
    assert exc.value.field == field and words in str(exc.value)


def test_weights_design_new_gains_and_keep_the_rest(lqr):
    heavier = lqr.with_weights({"R": 4.0})
    K0, K1 = np.array(lqr.gains()["K"]), np.array(heavier.gains()["K"])
    assert np.linalg.norm(K1) < np.linalg.norm(K0)                     # more expensive torque
    assert heavier.gains()["weights"]["Q"] == lqr.gains()["weights"]["Q"]
    assert heavier.gains()["preset"] == "armlab+custom"
    diag = lqr.with_weights({"Q": [1e4, 1, 1, 1, 1, 1]})               # a diagonal is accepted
    assert np.allclose(np.diag(diag.gains()["weights"]["Q"]), [1e4, 1, 1, 1, 1, 1])
    kal = make_controller("lqr-kalman", ARM, weights={"torque_noise": 0.1})
    assert kal.gains()["weights"]["torque_noise"] == 0.1
    fin = make_controller("lqr-finite", ARM, weights={"horizon": 0.5})
    assert fin.gains()["horizon_steps"] == 500
    with pytest.raises(GainError, match="horizon"):
        fin.with_weights({"horizon": 1e-5})
    with pytest.raises(GainError, match="designed from weights"):
        fin.with_gains({"K": [[1, 0, 0, 0, 0, 0]]})


def test_gains_are_json_and_name_the_state_and_measurement(lqr):
    g = json.loads(json.dumps(lqr.gains()))
    assert g["state"] == ["theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot"]
    assert g["measurement"] == ["theta", "q1", "q2", "theta_dot"]
    assert np.array(g["K"]).shape == (1, 6) and np.array(g["L"]).shape == (6, 4)
    assert g["max_eigenvalue_magnitude"] < 1
    for name in ("pd", "lqr-kalman", "lqr-finite"):
        json.dumps(make_controller(name, ARM).gains())
    for name in ("computed-torque", "pid"):
        json.dumps(make_controller(name, SCARA).gains())


@pytest.mark.parametrize("name, rig, gains", [
    ("pd", ARM, {"kp": 1e6}),
    ("computed-torque", SCARA, {"kp": [1e7, 100, 100]}),
    ("pid", SCARA, {"kd": [1e6, 10, 10]}),
])
def test_unstable_simple_gains_are_refused(name, rig, gains):
    ctl = make_controller(name, rig)
    before = ctl.gains()
    with pytest.raises(GainError, match="largest closed-loop eigenvalue magnitude"):
        ctl.with_gains(gains)
    assert ctl.gains() == before
    assert ctl.with_gains(gains, force=True).gains()["forced"]


def test_shape_errors_for_the_scara():
    ct = make_controller("computed-torque", SCARA)
    with pytest.raises(GainError, match=r"gains.kp .*expected \(3,\)"):
        ct.with_gains({"kp": [1, 2]})
    with pytest.raises(GainError, match="must be three numbers > 0"):
        ct.with_weights({"bandwidth": [10, -1, 10]})


# ---------------------------------------------------------------- bumpless changes
def test_same_gains_swapped_in_mid_run_change_nothing():
    a = make_controller("lqr-kalman", ARM)
    b = make_controller("lqr-kalman", ARM)
    rng = np.random.default_rng(1)
    ys = [Y + rng.normal(size=5) * [1e-3, 0.1, 1e-6, 1e-6, 1e-6] for _ in range(300)]
    sp = np.array([0.3])
    ref = [b.step(y, sp) for y in ys]
    out = [a.step(y, sp) for y in ys[:150]]
    new = a.with_weights({})          # same design, new object
    new.transfer_state(a)
    out += [new.step(y, sp) for y in ys[150:]]
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)


def test_a_gains_change_carries_the_estimate_over():
    a = make_controller("lqr", ARM)
    for _ in range(200):
        a.step(Y, np.array([0.1]))
    new = a.with_weights({"R": 3.0})
    new.transfer_state(a)
    np.testing.assert_array_equal(new._est.x_pred, a._est.x_pred)
    fresh = a.with_weights({"R": 3.0})
    u_new, u_fresh = new.step(Y, np.array([0.1])), fresh.step(Y, np.array([0.1]))
    assert abs(u_new - u_fresh) > 1e-3          # the fresh one would start from x̂ = 0: a bump


def test_pid_integrator_transfer_is_bumpless():
    a = make_controller("pid", SCARA)
    y = np.array([0.1, 0.4, 0.2, 0, 0, 0])
    sp = np.array([0.12, 0.41, 0.21])
    for _ in range(300):
        u_last = a.step(y, sp).copy()
    new = a.with_weights({"bandwidth": [15, 15, 15]})
    new.transfer_state(a)
    np.testing.assert_allclose(new.step(y, sp), u_last, rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- validators (hypothesis)
finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6))
def test_matrix_accepts_a_row_given_flat(v):
    np.testing.assert_array_equal(matrix("g.K", v, (1, 6)), np.array([v]))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 8), st.integers(1, 8), st.integers(1, 8), st.integers(1, 8))
def test_matrix_refuses_every_other_shape(r, c, r2, c2):
    if (r, c) == (r2, c2) or (1 in (r2, c2) and r * c == r2 * c2):
        return
    with pytest.raises(GainError, match=rf"expected \({r2}, {c2}\)"):
        matrix("g.X", np.zeros((r, c)).tolist(), (r2, c2))


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=4, max_size=4), st.integers(0, 3),
       st.sampled_from([math.nan, math.inf, -math.inf]))
def test_matrix_names_the_non_finite_entry(v, i, bad):
    v = list(v)
    v[i] = bad
    with pytest.raises(GainError, match=rf"entry \[{i // 2}, {i % 2}\]"):
        matrix("g.X", [v[:2], v[2:]], (2, 2))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_psd_check_agrees_with_the_eigenvalues(n, seed):
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, n))
    psd = G @ G.T                                      # ⪰ 0 (maybe singular)
    np.testing.assert_allclose(symmetric_psd("w.Q", psd), psd)
    lam = rng.uniform(0.1, 10, n)
    lam[rng.integers(n)] = -rng.uniform(0.1, 10)       # one clearly negative eigenvalue
    Qm, _ = np.linalg.qr(rng.normal(size=(n, n)))
    with pytest.raises(GainError, match="semidefinite"):
        symmetric_psd("w.Q", Qm @ np.diag(lam) @ Qm.T)
    with pytest.raises(GainError, match="definite"):
        symmetric_psd("w.R", psd - np.eye(n) * (np.max(np.linalg.eigvalsh(psd)) + 1), definite=True)
