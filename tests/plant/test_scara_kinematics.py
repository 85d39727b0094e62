"""SCARA kinematics: FK (5.1), IK (5.2), Jacobian, frames (physics-notes.md §5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.errors import InputError
from plant.rig import load_rig
from plant.scara.kinematics import UnreachableError, forward, frames, inverse, inverse_all, jacobian, reach

RIG = load_rig("chula2-default")
A1, A2 = RIG.link1.length, RIG.link2.length
LIM = RIG.limits
STROKE = RIG.link3.stroke

joint_q = st.tuples(
    st.floats(*LIM.theta1), st.floats(*LIM.theta2), st.floats(0.0, STROKE),
).map(np.array)


@pytest.mark.parametrize("q, p", [
    ((0.0, 0.0, 0.0), (1.1, 0.0, 0.0)),
    ((math.pi / 2, 0.0, 0.2), (0.0, 1.1, 0.2)),
    ((0.0, math.pi / 2, 0.3), (0.7, 0.4, 0.3)),
    ((math.pi / 2, -math.pi / 2, 0.1), (0.4, 0.7, 0.1)),
    ((math.pi, 0.0, 0.5), (-1.1, 0.0, 0.5)),
])
def test_forward_known_poses(q, p):
    assert np.allclose(forward(RIG, q), p, atol=1e-12)


def test_forward_and_jacobian_broadcast_over_batches():
    Q = np.array([[0.0, 0.0, 0.0], [0.3, 1.0, 0.2], [-1.0, -0.5, 0.4]])
    P, J = forward(RIG, Q), jacobian(RIG, Q)
    assert P.shape == (3, 3) and J.shape == (3, 3, 3)
    for k in range(3):
        assert np.allclose(P[k], forward(RIG, Q[k])) and np.allclose(J[k], jacobian(RIG, Q[k]))


@settings(max_examples=300, deadline=None)
@given(joint_q)
def test_fk_ik_identity_both_elbows(q):
    p = forward(RIG, q)
    both = inverse_all(RIG, p)
    assert both.shape == (2, 3)
    for row in both:
        assert np.max(np.abs(forward(RIG, row) - p)) < 1e-9
    assert both[0, 1] >= 0.0 >= both[1, 1]
    # The pose came from inside the limits, so a limited solution exists.
    q_ik = inverse(RIG, p, q_ref=q)
    assert np.max(np.abs(forward(RIG, q_ik) - p)) < 1e-9
    if abs(math.sin(q[1])) > 1e-3:  # away from the singular stretched arm the pose itself comes back
        assert np.allclose(q_ik, q, atol=1e-6)
        elbow = 1 if q[1] > 0 else -1
        assert np.allclose(inverse(RIG, p, elbow=elbow), q, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.3001, 1.0999), st.floats(-math.pi, math.pi), st.floats(0.0, STROKE))
def test_ik_fk_identity_over_the_geometric_workspace(r, phi, z):
    p = np.array([r * math.cos(phi), r * math.sin(phi), z])
    for row in inverse_all(RIG, p):
        assert np.max(np.abs(forward(RIG, row) - p)) < 1e-9


@pytest.mark.parametrize("p", [(1.3, 0.0, 0.1), (0.2, 0.0, 0.1), (0.0, 0.0, 0.0)])
def test_ik_refuses_targets_beyond_reach(p):
    with pytest.raises(UnreachableError) as exc:
        inverse(RIG, p)
    msg = str(exc.value)
    assert f"target ({p[0]!r}, {p[1]!r}, {p[2]!r}) m is out of reach" in msg
    assert f"radius {math.hypot(p[0], p[1]):.3f} m, reachable 0.300..1.100 m" in msg
    assert exc.value.violated == ("reach",)
    with pytest.raises(UnreachableError):
        inverse_all(RIG, p)
    assert isinstance(exc.value, InputError)


def test_ik_message_exact_for_the_example():
    with pytest.raises(UnreachableError, match=r"^target \(1\.3, 0\.0, 0\.1\) m is out of reach: "
                                               r"radius 1\.300 m, reachable 0\.300\.\.1\.100 m$"):
        inverse(RIG, (1.3, 0.0, 0.1))


def test_ik_refuses_targets_behind_the_270_degree_sweep():
    with pytest.raises(UnreachableError) as exc:
        inverse(RIG, (-1.0, 0.0, 0.1))
    msg = str(exc.value)
    assert "needs theta1 = 2.82 rad, outside limits.theta1 = [-2.356, 2.356]" in msg
    assert "needs theta1 = -2.82 rad" in msg and exc.value.violated == ("theta1",)


def test_ik_refuses_targets_inside_the_180_degree_elbow_sweep():
    # r = 0.5 m needs |θ₂| = 2.37 rad > π/2: reachable geometrically, not within limits.
    with pytest.raises(UnreachableError) as exc:
        inverse(RIG, (0.5, 0.0, 0.1))
    msg = str(exc.value)
    assert "radius 0.500 m, reachable 0.300..1.100 m (0.806..1.100 m within limits.theta2)" in msg
    assert "outside limits.theta2 = [-1.571, 1.571]" in msg and exc.value.violated == ("theta2",)


@pytest.mark.parametrize("z", [-0.01, STROKE + 0.01])
def test_ik_refuses_d3_outside_the_stroke(z):
    with pytest.raises(UnreachableError, match=r"outside 0 <= d3 <= stroke = 0\.500 m") as exc:
        inverse(RIG, (1.0, 0.0, z))
    assert exc.value.violated == ("d3",)


def test_ik_picks_the_elbow_inside_the_limits_and_honours_q_ref():
    phi = 2.618  # 150°: only elbow +1 keeps θ₁ ≤ 2.356
    p = (math.cos(phi), math.sin(phi), 0.2)
    q = inverse(RIG, p)
    assert q[1] > 0 and LIM.theta1[0] <= q[0] <= LIM.theta1[1]
    with pytest.raises(UnreachableError, match="elbow -1 needs theta1"):
        inverse(RIG, p, elbow=-1)
    # Both elbows valid: default elbow +1, q_ref selects the nearer one.
    p = forward(RIG, (0.2, -0.8, 0.1))
    assert inverse(RIG, p)[1] > 0
    assert np.allclose(inverse(RIG, p, q_ref=(0.0, -1.0, 0.0)), (0.2, -0.8, 0.1), atol=1e-9)
    with pytest.raises(InputError):
        inverse(RIG, p, elbow=2)


def test_reach():
    assert reach(RIG) == pytest.approx((0.3, 1.1))
    lo, hi = reach(RIG, within_limits=True)
    assert lo == pytest.approx(math.hypot(A1, A2), abs=1e-3) and hi == pytest.approx(1.1)


@settings(max_examples=100, deadline=None)
@given(joint_q)
def test_jacobian_matches_finite_differences(q):
    eps = 1e-6
    fd = np.column_stack([(forward(RIG, q + eps * e) - forward(RIG, q - eps * e)) / (2 * eps) for e in np.eye(3)])
    assert np.allclose(jacobian(RIG, q), fd, atol=1e-8)
    assert np.linalg.det(jacobian(RIG, q)[:2, :2]) == pytest.approx(A1 * A2 * math.sin(q[1]), abs=1e-12)


def test_frames_are_consistent_with_forward():
    q = np.array([0.4, -0.9, 0.3])
    f = frames(RIG, q)
    assert set(f) >= {"p_base", "p_joint2", "p_tool", "p_quill_top", "p_quill_bottom"}
    assert np.allclose(f["p_tool"], forward(RIG, q))
    assert np.linalg.norm(f["p_joint2"] - f["p_base"]) == pytest.approx(A1)
    assert np.linalg.norm(f["p_joint3"] - f["p_joint2"]) == pytest.approx(A2)
    assert np.allclose(f["p_quill_top"] - f["p_quill_bottom"], (0.0, 0.0, STROKE))
    assert np.allclose(f["p_quill_bottom"], f["p_tool"])
