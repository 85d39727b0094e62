"""Design math: seed weights, dlqr, finite-horizon recursion, DARE observer, Kalman forms.

physics-notes.md §7 is the reference for every formula checked here.
"""

from __future__ import annotations

import csv

import control
import numpy as np
import pytest

from controllers.armmodel import arm_design_model
from controllers.estimators import Estimator, filter_gain, kalman_gain, observer_gain, torque_process_noise
from controllers.lqr import armlab_weights, finite_horizon_gains, lqr_gain, seed_weights
from plant.rig import load_rig, with_values
from plant.thesis import data_dir

# physics-notes §4 and §7's reference numbers (gains, observer, strain covariance) are over the clamped-free
# modal states: the file pins that mode set (the default structure is pinned-free, plant/flexarm/structure.py)
ARM = with_values(load_rig("flexarm-default"), {"model.boundary": "clamped-free"})
DM = arm_design_model(ARM)


def _csv_matrix(name: str) -> np.ndarray:
    with open(data_dir() / name, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))[1:]
    return np.array([[float(v) for v in r[1:]] for r in rows])


def test_seed_weights_are_the_thesis_tables():
    w = seed_weights(2)
    np.testing.assert_array_equal(w["Q"], _csv_matrix("lqr_Q_state_weight.csv"))
    np.testing.assert_array_equal(w["R"], _csv_matrix("lqr_R_input_weight.csv"))
    np.testing.assert_array_equal(w["S"], _csv_matrix("lqr_S_terminal_weight.csv"))


def test_seed_weights_give_the_reference_gain_of_physics_notes():
    # physics-notes.md §7: "the rig gives K = [3.0988, 59.904, −359.917, 3.1106, 0.04658, −0.17911]"
    w = seed_weights(2)
    K, _ = lqr_gain(DM.A, DM.B, w["Q"], w["R"])
    np.testing.assert_allclose(K[0], [3.0988, 59.904, -359.917, 3.1106, 0.04658, -0.17911], rtol=2e-4)


def test_design_model_matches_the_plant():
    # z = C x reproduces [θ, q, θ̇], and Y maps the driver's y onto the same z
    from plant.flexarm.model import arm_model, output_matrix

    m = arm_model(ARM)
    x = np.array([0.3, 0.01, -0.002, 1.5, 0.2, -0.1])
    y = output_matrix(m) @ x
    np.testing.assert_allclose(DM.Y @ y, DM.C @ x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(DM.C @ x, [0.3, 0.01, -0.002, 1.5])
    # measurement covariance from [sensors]: Δ²/12, tach², σ²(CᵀC)⁻¹
    s = ARM.sensors
    assert DM.Rz[0, 0] == pytest.approx(s.encoder_step**2 / 12)
    assert DM.Rz[3, 3] == pytest.approx(s.tach_noise**2)
    assert np.sqrt(np.diag(DM.Rz)[1:3]) / s.strain_noise == pytest.approx([71.4, 14.3], abs=0.05)  # §4


def test_finite_horizon_gains_converge_backwards_to_dlqr():
    w = armlab_weights(DM)
    K_inf, _ = lqr_gain(DM.A, DM.B, w["Q"], w["R"])
    H = 3000
    Ks = finite_horizon_gains(DM.A, DM.B, w["Q"], w["R"], np.diag(np.diag(w["Q"]) * 0 + 1.0), H)
    err = np.linalg.norm(Ks[:, 0, :] - K_inf, axis=1) / np.linalg.norm(K_inf)
    # at the horizon the gain comes from S alone: (BᵀSB + R)⁻¹BᵀSA
    S = np.eye(DM.n)
    np.testing.assert_allclose(Ks[-1], np.linalg.solve(DM.B.T @ S @ DM.B + w["R"], DM.B.T @ S @ DM.A))
    assert err[-1] > 0.5                      # far from steady state at the horizon
    assert err[0] < 1e-9                      # converged H samples back
    # geometric convergence going backwards: the worst error beyond j samples back shrinks
    back = err[::-1]
    worst = np.maximum.accumulate(back[::-1])[::-1]   # max over everything at least j samples back
    assert worst[300] < 0.1 * back[0] and worst[1000] < 1e-5 and worst[2000] < 1e-8


def test_finite_horizon_with_the_seed_weights_converges_too():
    w = seed_weights(2)
    K_inf, _ = lqr_gain(DM.A, DM.B, w["Q"], w["R"])
    Ks = finite_horizon_gains(DM.A, DM.B, w["Q"], w["R"], w["S"], 20000)
    err = np.linalg.norm(Ks[:, 0, :] - K_inf, axis=1) / np.linalg.norm(K_inf)
    # the seed weights leave the first mode nearly undamped: slow, but converging
    assert err[0] < err[10000] < err[19000] and err[0] < 6e-3


def test_observer_gain_is_the_predictor_form_of_the_dare():
    Qo, Ro = seed_weights(2)["Q"], 2.0 * np.eye(4)
    L, X = observer_gain(DM.A, DM.C, Qo, Ro)
    A, C = DM.A, DM.C
    np.testing.assert_allclose(L, A @ X @ C.T @ np.linalg.inv(C @ X @ C.T + Ro), rtol=1e-9, atol=1e-12)
    # X solves the (forward, corrected: §6 G2) Riccati equation
    res = A @ X @ A.T - A @ X @ C.T @ np.linalg.solve(C @ X @ C.T + Ro, C @ X @ A.T) + Qo - X
    assert np.max(np.abs(res)) < 1e-6 * np.max(np.abs(X))
    # dlqe with the same matrices returns the same predictor gain (physics-notes §7)
    L2, _, _ = control.dlqe(A, np.eye(6), C, Qo, Ro)
    np.testing.assert_allclose(L, L2, rtol=1e-8, atol=1e-10)
    # and the thesis's pattern: rows of θ, q₁, q₂, θ̇ ≈ identity (Q ≫ R)
    np.testing.assert_allclose(np.diag(L[:4, :4]), 1.0, atol=0.011)


def test_kalman_covariance_recursion_with_the_leading_A_converges_the_seed_form_does_not():
    # physics-notes.md §6 G4: P(k+1) = APAᵀ − **A**PCᵀ(CPCᵀ + R)⁻¹CPAᵀ + GQGᵀ; the weights of its check
    QN, RN = seed_weights(2)["Q"], 2.0 * np.eye(4)
    _, P_ss = kalman_gain(DM.A, DM.C, QN, RN)
    A, C = DM.A, DM.C
    P = np.eye(6) * 1e-6
    P_seed = P.copy()
    for _ in range(20000):
        S = C @ P @ C.T + RN
        P = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(S, C @ P @ A.T) + QN
        Ss = C @ P_seed @ C.T + RN
        P_seed = A @ P_seed @ A.T - P_seed @ C.T @ np.linalg.solve(Ss, C @ P_seed @ A.T) + QN
    assert np.max(np.abs(P - P_ss)) < 1e-6 * np.max(np.abs(P_ss))
    assert np.max(np.abs(P_seed - P_ss)) > 10 * np.max(np.abs(P_ss))       # far off
    assert np.max(np.abs(P_seed - P_seed.T)) > 1e-3 * np.max(np.abs(P_seed))  # and asymmetric


def test_filter_form_recursion_equals_dlqe_predictor_recursion():
    """The recursion the controllers run is the filter form; its prediction is dlqe's predictor."""
    QN, RN = torque_process_noise(DM.B, 0.02), DM.Rz
    L, P, _ = control.dlqe(DM.A, np.eye(6), DM.C, QN, RN)
    M = filter_gain(P, DM.C, RN)
    np.testing.assert_allclose(DM.A @ M, L, rtol=1e-9, atol=1e-12)   # MATLAB-style M vs python-control L
    est = Estimator(DM.A, DM.B, DM.C, DM.Y, M)
    rng = np.random.default_rng(0)
    x_pred = np.zeros(6)
    for _ in range(200):
        y = rng.normal(size=5) * [0.1, 0.5, 1e-5, 1e-5, 1e-5]
        u = rng.normal()
        x_filt = est.correct(y).copy()
        est.predict(u)
        z = DM.Y @ y
        # the predictor form with L (seed appendix D, hats restored: §6 G5)
        x_pred = DM.A @ x_pred + DM.B[:, 0] * u + L @ (z - DM.C @ x_pred)
        np.testing.assert_allclose(est.x_pred, x_pred, rtol=1e-9, atol=1e-12)
        assert not np.allclose(x_filt, x_pred)   # x̂(k|k) is a different quantity
