"""The amplifier as a rig option: ``motor.amplifier = "current" | "voltage"``.

Behind a voltage amplifier the back-EMF b = K_T·K_E/R damps the motor shaft and the winding lags the
torque by L/R. The references are not our modal model: the complex roots of the continuum
Euler–Bernoulli frequency equation with the hub's impedance J_h s² + b s/(1 + T s) in its root boundary
condition (derived from Hamilton's principle below, solved by a secant iteration), and the no-load
speed V/K_E of a DC motor.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from plant.errors import RigError
from plant.flexarm.kernel import build_arm_plant
from plant.flexarm.model import arm_model, linearize
from plant.rig import dumps_rig, load_rig, loads_rig, rig_digest, with_values
from plant.simulate import simulate

from continuum import continuum_det, secant_root

RIG = load_rig("flexarm-default")


def voltage(rig=RIG, modes: int | None = None):
    out = replace(rig, motor=replace(rig.motor, amplifier="voltage"))
    return out if modes is None else replace(out, model=replace(out.model, modes=modes))


def first_two(eigs: np.ndarray) -> np.ndarray:
    eigs = eigs[np.imag(eigs) > 1.0]
    return eigs[np.argsort(np.imag(eigs))][:2]


def zeta(s: complex) -> float:
    return -s.real / abs(s)


def test_the_default_is_a_current_amplifier_and_the_file_is_unchanged():
    m = RIG.motor
    assert m.amplifier == "current" and m.back_emf_damping == 0.0 and m.electrical_time_constant == 0.0
    assert "amplifier" not in dumps_rig(RIG)          # digests of rig versions stored before the option stay
    v = voltage()
    assert 'amplifier = "voltage"' in dumps_rig(v) and loads_rig(dumps_rig(v)) == v
    assert rig_digest(v) != rig_digest(RIG)
    # seed 001 appendix A: K_T 0.1186 N m/A, K_E 0.1184 V s/rad, R 0.62 Ω, L 0.7 mH
    assert v.motor.back_emf_damping == pytest.approx(0.1186 * 0.1184 / 0.62)
    assert v.motor.electrical_time_constant == pytest.approx(7.0e-4 / 0.62)


def test_an_unknown_amplifier_names_the_field_the_value_and_the_choices():
    with pytest.raises(RigError) as e:
        with_values(RIG, {"motor.amplifier": "pwm"})
    msg = str(e.value)
    assert "motor.amplifier" in msg and "pwm" in msg and "'current'" in msg and "'voltage'" in msg
    with pytest.raises(RigError, match="motor.amplifier"):
        with_values(RIG, {"motor.amplifier": 3})
    assert with_values(RIG, {"motor.amplifier": "voltage"}).motor.amplifier == "voltage"


def test_the_design_model_damps_the_released_arm_as_the_continuum_does():
    """Design model (back-EMF, no winding) against the continuum with Z(s) = b s: the first two hub-free
    modes' complex roots to 1e-7, and the damping the issue measured (1.5–1.7 %)."""
    rig = voltage(modes=8)
    b = rig.motor.back_emf_damping
    A, _ = linearize(arm_model(rig))
    for lam in first_two(np.linalg.eigvals(A)):
        s = secant_root(lambda s: continuum_det(s, rig, lambda s: b * s), lam)
        assert abs(lam - s) < 1e-7 * abs(s), (lam, s)
        assert 0.012 < zeta(s) < 0.018, zeta(s)
    # with a current amplifier the same roots are undamped (the reference reduces to the exact frequencies)
    A, _ = linearize(arm_model(replace(rig, motor=RIG.motor)))
    for lam in first_two(np.linalg.eigvals(A)):
        s = secant_root(lambda s: continuum_det(s, rig, lambda s: 0.0 * s), lam)
        assert abs(s.real) < 1e-9 * abs(s) and abs(lam - s) < 1e-7 * abs(s)


def test_the_simulator_keeps_the_winding_lag_as_the_continuum_with_it():
    """The kernel's exactly integrated linear part (back-EMF through the L/R lag) against the continuum
    with Z(s) = b s / (1 + (L/R) s): roots to 1e-7. The lag takes a little of the damping away."""
    rig = voltage(modes=8)
    b, T = rig.motor.back_emf_damping, rig.motor.electrical_time_constant
    p = build_arm_plant(rig)
    hs = p.h / int(p.params.ip[7])
    lam_k = first_two(np.log(np.linalg.eigvals(p.params.E_full).astype(complex)) / hs)
    no_lag = first_two(np.linalg.eigvals(linearize(arm_model(rig))[0]))
    for lam, lam0 in zip(lam_k, no_lag):
        s = secant_root(lambda s: continuum_det(s, rig, lambda s: b * s / (1 + T * s)), lam)
        assert abs(lam - s) < 1e-7 * abs(s), (lam, s)
        assert zeta(s) < zeta(lam0)


def test_a_constant_command_runs_the_arm_up_to_the_no_load_speed():
    """u (N m of stall torque) behind a voltage amplifier is V = (R/K_T)u: the motor runs up to V/K_E = u/b,
    with the rigid time constant J_T/b; behind a current amplifier it keeps accelerating at u/J_T."""
    rig = voltage()
    u, b = 0.01, rig.motor.back_emf_damping
    tau = arm_model(rig).J_T / b
    duration = 3 * tau
    n = int(round(duration * rig.sampling.rate))
    w = np.asarray(simulate(rig, np.full(n, u), duration, noise=False).columns["theta_dot"])
    # averaged over 0.2 s: the beam's first mode (9.4 Hz) rings about the rigid run-up
    for frac in (1.0, 2.0, 2.9):
        k = int(round(frac * tau * rig.sampling.rate))
        t = np.arange(k - 100, k + 100) * rig.sampling.period
        assert np.mean(w[k - 100:k + 100]) == pytest.approx(np.mean(u / b * (1 - np.exp(-t / tau))), rel=0.01)
    cur = np.asarray(simulate(RIG, np.full(n, u), duration, noise=False).columns["theta_dot"])
    t = np.arange(n - 200, n) * RIG.sampling.period
    assert np.mean(cur[-200:]) == pytest.approx(u * np.mean(t) / arm_model(RIG).J_T, rel=0.01)
