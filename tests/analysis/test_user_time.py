"""The time ``t`` in user effects (spec §3.2): simulated on the record's clock, fitted by the analysis.

A term that reads ``t`` makes the arm kernel carry a clock in its state (``plant.flexarm.kernel``):
0 at the start of a simulation (or its ``t0``), the record's first time in the analysis.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant.effects import register_user
from plant.effects.user import load_effects
from plant.rig import load_rig
from plant.simulate import simulate, simulate_full

RIG = load_rig("flexarm-default")
W = 3.0          # rad/s
A_TRUE = 0.04    # N m


def _effect(name: str, enters: str, a0: float = 0.0) -> list:
    return load_effects(f'[effect.{name}]\nphysics = "a periodic disturbance torque"\nenters = "{enters}"\n'
                        f'expression = "a * sin({W} * t)"\nparams = {{ a = {a0} }}\nbounds = {{ a = [-0.2, 0.2] }}\n')


def _pulses(n: int) -> np.ndarray:
    k = np.arange(n)
    return 0.3 * np.sign(np.sin(2 * np.pi * 0.4 * k * RIG.sampling.period))


@pytest.mark.parametrize("t0", [0.0, 5.0])
def test_a_delivered_torque_in_t_is_the_command_plus_that_torque_at_each_sample(t0):
    """``a·sin(ωt)`` entering the delivered torque, evaluated once per sample at its time t_k = t0 + k h,
    is exactly the record simulated with the command U_k + a·sin(ω t_k) and no user term."""
    register_user(_effect("dist_u", "delivered_torque"))
    n = 3000
    U = _pulses(n)
    tk = t0 + np.arange(n) * RIG.sampling.period
    with_term = simulate_full(RIG, U, n * RIG.sampling.period, [f"user:dist_u:a={A_TRUE}"], noise=False, t0=t0)
    by_hand = simulate_full(RIG, U + A_TRUE * np.sin(W * tk), n * RIG.sampling.period, [], noise=False, t0=t0)
    for c in ("theta", "theta_dot", "eps1"):
        np.testing.assert_allclose(with_term.record[c], by_hand.record[c], rtol=0, atol=1e-12 * np.max(np.abs(by_hand.record[c])))
    assert np.max(np.abs(with_term.record["theta"] - simulate(RIG, U, n * RIG.sampling.period, noise=False, t0=t0)["theta"])) > 1e-3


def test_a_hub_torque_in_t_follows_the_clock_inside_each_sample():
    """The same torque at the hub, inside the integration: it differs from the per-sample (held) version
    only by the hold, about h/2 of phase, a fraction ωh/2 of the disturbance's own effect."""
    register_user(_effect("dist_u", "delivered_torque") + _effect("dist_h", "hub_torque"))
    n = 3000
    U = _pulses(n)
    T = n * RIG.sampling.period
    base = simulate(RIG, U, T, [], noise=False)["theta_dot"]
    held = simulate(RIG, U, T, [f"user:dist_u:a={A_TRUE}"], noise=False)["theta_dot"]
    inside = simulate(RIG, U, T, [f"user:dist_h:a={A_TRUE}"], noise=False)["theta_dot"]
    effect = np.max(np.abs(held - base))
    assert effect > 1e-2
    assert np.max(np.abs(inside - held)) < 5 * W * RIG.sampling.period / 2 * effect


def test_the_analysis_fits_a_term_in_t_on_a_record_that_does_not_start_at_zero():
    """A periodic disturbance a·sin(ωt) hidden in a record whose clock starts at 5 s: given the effect,
    the analysis names it and fits a (the clock is the record's: a phase error of 15 rad would not fit)."""
    from analysis.api import analyze

    ue = _effect("dist", "hub_torque")
    register_user(ue)
    rec = simulate(RIG, _pulses(12000), 12.0, [f"user:dist:a={A_TRUE}"], seed=7, t0=5.0)
    assert rec.t[0] == pytest.approx(5.0)
    out = analyze(RIG, rec, user_effects=ue, terms=False).to_json()
    assert out["verdict"] == ["user:dist"], out["verdict"]
    a = out["effects"][0]["params"]["a"]
    assert a == pytest.approx(A_TRUE, rel=0.05)
    assert out["explained"] is True
