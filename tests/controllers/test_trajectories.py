"""Setpoint schedules: quintic profile, straight Cartesian lines, arm θ limits and torque share."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import validate_arm_setpoint
from controllers.trajectories import (Hold, Move, SetpointError, arm_theta_limits, cartesian_path, plan_arm_move,
                                      plan_cartesian_move, plan_move, quintic)
from plant.flexarm.model import arm_model
from plant.rig import load_rig, with_values
from plant.scara.kinematics import forward, jacobian

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


def _fd_check(sched, ts, n):
    """sample_full's velocity and acceleration against central differences of its positions."""
    d = 1e-5
    for t in ts:
        f = sched.sample_full(t)
        p_m, p_p = sched.sample(t - d), sched.sample(t + d)
        np.testing.assert_allclose(f[n:2 * n], (p_p - p_m) / (2 * d), rtol=1e-5, atol=1e-6)
        v_m, v_p = sched.sample_full(t - d)[n:2 * n], sched.sample_full(t + d)[n:2 * n]
        np.testing.assert_allclose(f[2 * n:], (v_p - v_m) / (2 * d), rtol=1e-4, atol=1e-4)


def test_quintic_ends_at_rest():
    assert quintic(0.0) == (0.0, 0.0, 0.0) and quintic(1.0) == (1.0, 0.0, 0.0)
    s, ds, dds = quintic(0.5)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875) and dds == pytest.approx(0.0)
    acc = max(abs(quintic(x)[2]) for x in np.linspace(0, 1, 20001))
    assert acc == pytest.approx(10 / math.sqrt(3), rel=1e-6)


def test_move_derivatives_are_consistent():
    m = Move(np.array([0.2, -1.0, 0.1]), np.array([1.0, 0.5, 0.3]), t0=0.5, duration=1.5)
    _fd_check(m, np.linspace(0.51, 1.99, 13), 3)
    np.testing.assert_array_equal(m.sample(0.0), [0.2, -1.0, 0.1])
    np.testing.assert_array_equal(m.sample(5.0), [1.0, 0.5, 0.3])
    step = Move(np.array([0.0]), np.array([1.0]), t0=1.0, duration=0.0)
    assert step.sample(0.999)[0] == 0.0 and step.sample(1.0)[0] == 1.0
    np.testing.assert_array_equal(Hold([0.3]).sample_full(7.0), [0.3, 0.0, 0.0])


def test_cartesian_move_is_a_straight_line_with_consistent_joint_rates():
    seg = plan_cartesian_move(SCARA, (0.85, -0.1, 0.2), (1.0, 0.15, 0.3), t0=0.2, duration=1.2)
    for t in np.linspace(0.2, 1.4, 25):
        f = seg.sample_full(t)
        p = forward(SCARA, f[:3])
        s = quintic((t - 0.2) / 1.2)[0]
        np.testing.assert_allclose(p, np.array([0.85, -0.1, 0.2]) + s * np.array([0.15, 0.25, 0.1]), atol=1e-12)
        # ṗ = J q̇
        np.testing.assert_allclose(jacobian(SCARA, f[:3]) @ f[3:6],
                                   np.array([0.15, 0.25, 0.1]) * quintic((t - 0.2) / 1.2)[1] / 1.2, atol=1e-10)
    _fd_check(seg, np.linspace(0.25, 1.35, 9), 3)


def test_a_square_path_is_continuous_at_the_corners():
    pts = [(0.85, -0.1, 0.25), (1.05, -0.1, 0.25), (1.05, 0.1, 0.25), (0.85, 0.1, 0.25), (0.85, -0.1, 0.25)]
    path = cartesian_path(SCARA, pts, t0=0.0, durations=0.8)
    assert path.t_end == pytest.approx(3.2)
    for seg in path.parts[1:]:
        a, b = path.sample_full(seg.t0 - 1e-9), path.sample_full(seg.t0 + 1e-9)
        np.testing.assert_allclose(a, b, atol=1e-6)   # at rest at each corner, same pose
        np.testing.assert_allclose(b[3:], 0.0, atol=1e-6)
    np.testing.assert_allclose(forward(SCARA, path.sample(10.0)), pts[-1], atol=1e-12)


def test_arm_theta_limits_come_from_the_rig_file_else_pi():
    assert arm_theta_limits(ARM) == (-math.pi, math.pi)
    narrow = with_values(ARM, {"limits.theta": [-1.0, 1.5]})
    assert arm_theta_limits(narrow) == (-1.0, 1.5)
    with pytest.raises(SetpointError, match=r"theta = 1.6: outside the hub-angle limits \[-1, 1.5\] rad"):
        validate_arm_setpoint(narrow, 1.6)
    with pytest.raises(SetpointError, match="duration"):
        validate_arm_setpoint(ARM, 0.5, duration=-1.0)
    with pytest.raises(SetpointError, match="finite"):
        validate_arm_setpoint(ARM, "1 rad")


@settings(max_examples=200, deadline=None)
@given(st.floats(-10, 10, allow_nan=False), st.one_of(st.none(), st.floats(-5, 700)))
def test_arm_validation_accepts_exactly_the_limits(theta, duration):
    ok_theta = -math.pi <= theta <= math.pi
    ok_duration = duration is None or 0 <= duration <= 600
    if ok_theta and ok_duration:
        assert validate_arm_setpoint(ARM, theta, duration) == theta
    else:
        with pytest.raises(SetpointError) as exc:
            validate_arm_setpoint(ARM, theta, duration)
        assert exc.value.field == ("theta" if not ok_theta else "duration")


def test_planned_arm_moves_keep_the_rigid_torque_within_half_the_peak():
    J = arm_model(ARM).J_T
    fastest = plan_arm_move(ARM, 0.0, 1.0)
    acc = max(abs(fastest.sample_full(t)[2]) for t in np.linspace(0, fastest.duration, 4001))
    assert J * acc == pytest.approx(0.5 * ARM.motor.peak_torque, rel=1e-4)
    short = plan_arm_move(ARM, 0.0, 1.0, duration=0.1)
    assert short.stretched and short.duration == pytest.approx(fastest.duration)
    assert plan_arm_move(ARM, 0.0, 1.0, duration=0.0).duration == 0.0
    with pytest.raises(SetpointError, match="theta"):
        plan_arm_move(ARM, 0.0, 4.0)


def test_plan_move_dispatches_by_rig_kind():
    assert isinstance(plan_move(ARM, [0.0], theta=0.5, duration=1.0), Move)
    with pytest.raises(SetpointError, match="takes theta"):
        plan_move(ARM, [0.0], joints=[0, 0, 0])
    m = plan_move(SCARA, [0.0, 0.5, 0.2], xyz=[0.95, 0.1, 0.3], duration=2.0)
    np.testing.assert_allclose(forward(SCARA, m.sample(10.0)), [0.95, 0.1, 0.3], atol=1e-12)
    j = plan_move(SCARA, [0.0, 0.5, 0.2], joints=[0.3, 0.6, 0.25])
    np.testing.assert_allclose(j.sample(j.t_end), [0.3, 0.6, 0.25])
