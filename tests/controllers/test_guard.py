"""The design guard (controllers.guard): gains checked over the hubs a rig has been.

References that do not share the guard's code: the rigid body's ZOH rate loop
θ̇⁺ = (1 − k_d h/J)θ̇ (stable iff k_d < 2J/h, with J the rigid inertia
J_hub + ρAL³/3 + m L² + J_tip written out here), the converged beam's own
eigenvalues, and the nominal closed loop of controllers.lqr.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.base import GainError
from controllers.guard import (check_robust, closed_loop_on, effective_inertia, mismatched_closed_loop_eigs,
                               robustness, with_hub_inertia)
from controllers.lqg import ArmLqg
from controllers.lqr import closed_loop_eigs
from controllers.pd import ArmPd
from controllers.registry import make_controller
from plant.flexarm.model import arm_model, discretize, linearize, output_matrix
from plant.rig import load_rig

RIG = load_rig("flexarm-default")
H = RIG.sampling.period


def rigid_inertia(rig) -> float:
    b, tip = rig.arm, rig.tip
    return rig.hub.inertia + b.density * b.area * b.length**3 / 3.0 + tip.mass * b.length**2 + tip.inertia


def test_with_the_plant_equal_to_the_model_the_mismatched_loop_is_the_nominal_one():
    for name in ("lqr", "lqr-kalman"):
        ctl = make_controller(name, RIG)
        dm = ctl.model
        a = np.sort_complex(closed_loop_on(ctl, RIG))
        b = np.sort_complex(closed_loop_eigs(dm.A, dm.B, ctl.design.K, dm.C, ctl.design.M))
        assert np.max(np.abs(a - b)) < 1e-10
    # and the formula itself, on a plant of another size than the model (x_p (3,), x̂ (2,))
    rng = np.random.default_rng(0)
    Ap, Bp, Cp = 0.5 * rng.normal(size=(3, 3)), rng.normal(size=(3, 1)), rng.normal(size=(2, 3))
    A, B, C, K, M = (0.5 * rng.normal(size=(2, 2)), rng.normal(size=(2, 1)), np.eye(2), rng.normal(size=(1, 2)),
                     0.3 * rng.normal(size=(2, 2)))
    # simulate the loop as written in words: s = x̂ + M(z − C x̂), u = −K s, x_p⁺ = Ap x_p + Bp u, x̂⁺ = A s + B u
    T = np.zeros((5, 5))
    for j in range(5):
        xp, xh = np.eye(5)[j, :3], np.eye(5)[j, 3:]
        s = xh + M @ (Cp @ xp - C @ xh)
        u = -K @ s
        T[:, j] = np.concatenate([Ap @ xp + Bp @ u, A @ s + B @ u])
    assert np.allclose(np.sort_complex(np.linalg.eigvals(T)),
                       np.sort_complex(mismatched_closed_loop_eigs(Ap, Bp, Cp, A, B, C, K, M)))


def test_a_rigid_arm_meets_its_rigid_inertia():
    # a beam a million times stiffer has no mode below the Nyquist rate: a rigid body, J_eff = J_T
    stiff = replace(RIG, arm=replace(RIG.arm, youngs_modulus=RIG.arm.youngs_modulus * 1e6))
    assert effective_inertia(stiff) == pytest.approx(rigid_inertia(stiff), rel=1e-9)


def _rate_threshold(N: int) -> float:
    """The k_d (N m s/rad) where τ = −k_p θ − k_d θ̇ (k_p tiny) loses stability on the N-mode beam (bisection)."""
    m = arm_model(replace(RIG, model=replace(RIG.model, modes=N)))
    A, B = discretize(*linearize(m), H)
    C = output_matrix(m)

    def stable(kd):
        return np.max(np.abs(np.linalg.eigvals(A - B @ (1e-3 * C[0:1] + kd * C[1:2])))) < 1.0

    lo, hi = 0.01, 20.0
    assert stable(lo) and not stable(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def test_the_rate_bound_is_where_a_tachometer_loop_goes_unstable():
    """On the beam with its six modes below 500 Hz, rate feedback loses stability within 2 % of 2·J_eff/h (the
    rigid body's θ̇⁺ = (1 − k_d h/J) θ̇ at exactly 2J/h); the 2-mode design model would allow a third more."""
    bound = 2 * effective_inertia(RIG) / H
    assert _rate_threshold(6) == pytest.approx(bound, rel=0.03)
    assert _rate_threshold(2) > 1.25 * bound


def test_the_effective_inertia_is_the_converged_beams():
    # the 2-mode design model overstates it; adding modes up to the Nyquist rate settles it near the hub's
    J = effective_inertia(RIG)
    assert RIG.hub.inertia < J < 1.05 * RIG.hub.inertia
    m2 = arm_model(RIG)
    _, B2 = discretize(*linearize(m2), H)
    assert H / B2[m2.n_modes + 1, 0] > 1.3 * J
    # above the bound the tachometer loop of a PD goes unstable on the converged beam as well
    N = 10
    m = arm_model(replace(RIG, model=replace(RIG.model, modes=N)))
    A, B = discretize(*linearize(m), H)
    Cy = output_matrix(m)
    kd = 1.05 * 2 * J / H
    assert np.max(np.abs(np.linalg.eigvals(A - B @ (kd * Cy[1:2])))) > 1.0


def test_default_gains_pass_on_the_default_rig():
    for name in ("pd", "lqr", "lqr-kalman", "open-loop"):
        rows = check_robust(make_controller(name, RIG), [RIG.hub.inertia])
        assert rows and all(r["stable"] for r in rows), (name, rows)


def test_a_rate_gain_tuned_on_one_hub_is_refused_for_a_lighter_version():
    pd = ArmPd(RIG, 2.0, 4.0)                       # kd = 4 N m s/rad: below 2·J_eff/h = 5.1 on the 2.5e-3 hub
    assert check_robust(pd, [RIG.hub.inertia])[0]["stable"]
    with pytest.raises(GainError) as e:
        check_robust(pd, [RIG.hub.inertia, RIG.hub.inertia / 10])
    msg = str(e.value)
    assert "hub.inertia = 0.00025" in msg and "2·J_eff/h" in msg and "force=true" in msg
    rows = check_robust(pd, [RIG.hub.inertia, RIG.hub.inertia / 10], force=True)
    assert [r["stable"] for r in rows] == [False, True]
    # a gain the nominal design model calls stable, between the converged bound and the 2-mode model's
    kd = 6.0
    assert np.max(np.abs(ArmPd(RIG, 2.0, kd)._eigs(2.0, kd, 0.0))) < 1.0
    with pytest.raises(GainError, match="2·J_eff/h"):
        check_robust(ArmPd(RIG, 2.0, kd), [RIG.hub.inertia])


def test_an_lqr_is_judged_on_each_hub_with_its_own_estimator():
    ctl = ArmLqg(RIG)
    rows = robustness(ctl, [RIG.hub.inertia, 10 * RIG.hub.inertia])
    assert [r["hub_inertia"] for r in rows] == [RIG.hub.inertia, 10 * RIG.hub.inertia]
    assert rows[0]["max_eigenvalue_magnitude"] < 1.0
    heavy = with_hub_inertia(RIG, 10 * RIG.hub.inertia)
    assert heavy.hub.inertia == 10 * RIG.hub.inertia and heavy.arm == RIG.arm
    # the default LQG, its estimator redesigned for a 10x hub, does not stabilise the mismatched loop
    # (|lambda| = 1.0034), and the guard says so in words
    assert rows[1]["max_eigenvalue_magnitude"] > 1.0
    with pytest.raises(GainError, match="design model is unstable"):
        check_robust(ctl, [RIG.hub.inertia, 10 * RIG.hub.inertia])
