"""Issue 4 "Must show", SCARA: a 0.2 m square in XY within 1 mm RMS by computed torque; IK limits.

Simulated with ``plant.simulate.simulate_full`` and the controller as its
callback (the plant kernel with the spec's encoder quantisation and
velocity noise); the error is |p_tool − p_ref| in the XY plane, the tool
point from the true joint states by the forward kinematics.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import make_controller, validate_scara_setpoint
from controllers.trajectories import SetpointError, cartesian_path, plan_joint_move
from plant.rig import load_rig
from plant.scara.dynamics import inverse_dynamics, scara_params
from plant.scara.kinematics import UnreachableError, forward, inverse
from plant.simulate import simulate_full

RIG = load_rig("chula2-default")
CENTRE, HALF, Z = (0.95, 0.0), 0.1, 0.25
SQUARE = [(CENTRE[0] + sx * HALF, CENTRE[1] + sy * HALF, Z) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]


def track(name: str, path, full_reference: bool, seed: int = 0):
    q0 = inverse(RIG, SQUARE[0])
    x0 = np.concatenate([q0, np.zeros(3)])
    ctl = make_controller(name, RIG)
    ctl.reset(x0)
    buf = np.zeros(9)

    def cb(k, t, y):
        path.sample_full(t, buf)
        return ctl.step(y, buf if full_reference else buf[:3])

    sim = simulate_full(RIG, cb, path.t_end + 0.3, noise=True, seed=seed, x0=x0)
    t = sim.record.t
    p = forward(RIG, sim.states[:, :3])
    p_ref = np.array([forward(RIG, path.sample(tt)) for tt in t])
    err = np.linalg.norm((p - p_ref)[:, :2], axis=1)
    U = np.stack([sim.record[c] for c in ("tau1", "tau2", "f3")], axis=1)
    return err, p, p_ref, U


@pytest.mark.parametrize("durations, full", [(1.0, False), (1.0, True), (None, False)])
def test_computed_torque_tracks_a_02m_square_within_1mm_rms(durations, full):
    path = cartesian_path(RIG, SQUARE, t0=0.1, durations=durations)
    err, p, p_ref, U = track("computed-torque", path, full)
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"square, durations {[round(s.duration, 3) for s in path.parts]} s, "
          f"{'full' if full else 'position-only'} reference: RMS {rms * 1e3:.4f} mm, max {err.max() * 1e3:.4f} mm")
    assert rms < 1e-3
    # it is a square: the reference corners are where they should be and the path spans 0.2 m
    assert np.ptp(p_ref[:, 0]) == pytest.approx(0.2, abs=1e-9) and np.ptp(p[:, 1]) == pytest.approx(0.2, abs=1e-3)
    lim = np.array([RIG.limits.tau1, RIG.limits.tau2, RIG.limits.f3])
    assert np.all(np.abs(U) <= lim + 1e-9)


def test_independent_pid_tracks_worse_but_holds_the_quill_by_gravity_compensation():
    path = cartesian_path(RIG, SQUARE, t0=0.1, durations=1.0)
    err_pid, p, _, _ = track("pid", path, False)
    err_ct, *_ = track("computed-torque", path, False)
    assert np.sqrt(np.mean(err_pid**2)) > 10 * np.sqrt(np.mean(err_ct**2))
    assert np.max(np.abs(p[:, 2] - Z)) < 1e-4          # d₃ held against m₃g


def test_pid_anti_windup_bounds_the_integral_while_saturated():
    pid = make_controller("pid", RIG)
    y = np.array([0.0, 0.5, 0.2, 0, 0, 0])
    far = np.array([2.0, -1.0, 0.45])                   # far target: every joint saturates
    for _ in range(5000):
        u = pid.step(y, far)
    lim = np.array([RIG.limits.tau1, RIG.limits.tau2, RIG.limits.f3])
    assert np.allclose(np.abs(u), lim)
    # joints 1–2 saturate on the proportional term alone: they never integrate; d₃ starts
    # unsaturated and integrates only until its command reaches the limit (one step's overshoot)
    e = far - y[:3]
    assert pid.integral[0] == 0.0 and pid.integral[1] == 0.0
    u3 = pid.kp[2] * e[2] + scara_params(RIG).m3 * RIG.gravity + pid.ki[2] * pid.integral[2]
    assert lim[2] <= u3 <= lim[2] + pid.ki[2] * e[2] * RIG.sampling.period + 1e-9
    frozen = pid.integral.copy()
    for _ in range(1000):
        pid.step(y, far)
    np.testing.assert_array_equal(pid.integral, frozen)
    # and it unwinds as soon as the error changes sign
    pid.step(y, np.array([0.0, 0.5, 0.1]))
    assert pid.integral[2] < frozen[2]


def test_planned_moves_respect_the_torque_share_and_stretch_short_durations():
    q0, q1 = [-2.0, 1.2, 0.05], [2.0, -1.2, 0.45]
    fastest = plan_joint_move(RIG, q0, q1)
    slow = plan_joint_move(RIG, q0, q1, duration=10.0)
    short = plan_joint_move(RIG, q0, q1, duration=0.2)
    assert short.stretched and short.duration == pytest.approx(fastest.duration, rel=1e-6)
    assert not slow.stretched and slow.duration == 10.0
    p = scara_params(RIG)
    lim = np.array([RIG.limits.tau1, RIG.limits.tau2, RIG.limits.f3])
    for move in (fastest, slow):
        ts = np.linspace(move.t0, move.t_end, 1500)
        Q = np.array([move.sample_full(t) for t in ts])
        tau = np.array([inverse_dynamics(r[:3], r[3:6], r[6:], p) for r in Q])
        share = np.max(np.abs(tau) / lim, axis=0)
        assert np.all(share <= 0.8 + 1e-3)
    assert np.max(share) < 0.1                                     # 10 s is leisurely
    Q = np.array([fastest.sample_full(t) for t in np.linspace(0, fastest.t_end, 1500)])
    tau = np.array([inverse_dynamics(r[:3], r[3:6], r[6:], p) for r in Q])
    assert np.max(np.abs(tau) / lim) == pytest.approx(0.8, abs=5e-3)  # the fastest one uses the share


@pytest.mark.parametrize("xyz, violated", [
    ((-1.0, 0.0, 0.2), "theta1"),         # behind the base: outside the 270° sweep of θ₁
    ((0.75, 0.0, 0.2), "theta2"),         # needs |θ₂| > 90°
    ((1.2, 0.0, 0.2), "reach"),
    ((0.9, 0.3, 0.7), "d3"),
])
def test_an_ik_target_outside_the_sweep_is_rejected(xyz, violated):
    with pytest.raises(UnreachableError) as exc:
        validate_scara_setpoint(RIG, xyz=list(xyz))
    assert violated in exc.value.violated and "out of reach" in str(exc.value)


def test_joint_targets_outside_the_limits_are_rejected_not_clipped():
    with pytest.raises(SetpointError, match=r"joints.theta1 = 2.5: outside the limits \[-2.356, 2.356\] rad"):
        validate_scara_setpoint(RIG, joints=[2.5, 0.0, 0.1])
    with pytest.raises(SetpointError, match="joints.d3"):
        validate_scara_setpoint(RIG, joints=[0.0, 0.0, -0.01])
    with pytest.raises(SetpointError, match="exactly one of joints or xyz"):
        validate_scara_setpoint(RIG, joints=[0, 0, 0.1], xyz=[1, 0, 0.1])
    with pytest.raises(SetpointError, match="finite"):
        validate_scara_setpoint(RIG, joints=[float("nan"), 0, 0.1])
    with pytest.raises(UnreachableError, match="leaves the workspace"):
        cartesian_path(RIG, [(0.9, -0.3, 0.2), (0.9, 0.9, 0.2)])


def _in_limits(q, tol=0.0):
    lim = RIG.limits
    return lim.theta1[0] - tol <= q[0] <= lim.theta1[1] + tol and lim.theta2[0] - tol <= q[1] <= lim.theta2[1] + tol \
        and -tol <= q[2] <= RIG.link3.stroke + tol


@settings(max_examples=150, deadline=None)
@given(st.floats(-1.3, 1.3), st.floats(-1.3, 1.3), st.floats(-0.1, 0.6))
def test_cartesian_validation_accepts_exactly_the_reachable_poses(x, y, z):
    try:
        q = validate_scara_setpoint(RIG, xyz=[x, y, z])
    except UnreachableError:
        # refused: then no joint configuration within the limits reaches it
        for e in (1, -1):
            try:
                qq = inverse(RIG, [x, y, z], elbow=e)
            except UnreachableError:
                continue
            assert not _in_limits(qq)
        return
    assert _in_limits(q, tol=1e-9)   # the IK's round-trip slack (plant.scara.kinematics)
    np.testing.assert_allclose(forward(RIG, q), [x, y, z], atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-3.5, 3.5), min_size=3, max_size=3))
def test_joint_validation_accepts_exactly_the_limits(q):
    if _in_limits(q):
        np.testing.assert_array_equal(validate_scara_setpoint(RIG, joints=q), q)
    else:
        with pytest.raises(SetpointError):
            validate_scara_setpoint(RIG, joints=q)
