"""Sweep / PRBS: the seed's 3-pole motor structure recovered within 10 %; FRF and ZOH exactness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.identify import identify
from analysis.identify.frf import welch
from analysis.identify.tffit import Structure, _series, zoh_response
from idhelp import RIG, damped_truth, record_from
from plant.excitation import excitation
from plant.motor import dc_gain, motor_params, motor_poles, simulate_motor
from plant.simulate import simulate

# seed 002 §2: amplifier pole + two motor poles (0643-33-004 datasheet, rotor alone: −763, −123 /s)
# + armature–tachometer resonance (here 250 Hz, ζ = 0.05)
MOTOR = motor_params(RIG, amplifier_time_constant=1 / (2 * math.pi * 40), tach_resonance=2 * math.pi * 250,
                     tach_damping=0.05)


def motor_record(seed: int, n: int = 20000):
    rng = np.random.default_rng(seed)
    u = 0.3 * np.repeat(rng.choice([-1.0, 1.0], n // 2 + 1), 2)[:n]  # PRBS, 2 ms hold
    out = simulate_motor(MOTOR, u, 1e-3, rng=rng, tach_noise=RIG.sensors.tach_noise,
                         encoder_step=RIG.sensors.encoder_step)
    return record_from({"torque": u, "theta": out["theta"], "theta_dot": out["theta_dot"]})


@pytest.mark.parametrize("seed", [0, 1])
def test_motor_sweep_recovers_its_three_poles_and_resonance(seed):
    res = identify(RIG, motor_record(seed))
    assert res["method"] == "sweep"
    fit = res["sweep"]["fit"]
    assert fit["structure"] == "motor", fit["structure_rule"]
    true = motor_poles(MOTOR)
    real_true = sorted([-true["amplifier"], *(-true["motor"].real)])
    real = sorted(-q["re"] for q in fit["poles"] if q["im"] == 0)
    assert np.allclose(real, real_true, rtol=0.10), (real, real_true)
    res_pole = [q for q in fit["poles"] if q["im"] > 0][0]
    assert res_pole["f_hz"] == pytest.approx(250.0, rel=0.10)
    assert res_pole["zeta"] == pytest.approx(0.05, rel=0.5)
    mo = fit["motor"]
    assert mo["amplifier_pole_per_s"] == pytest.approx(true["amplifier"], rel=0.10)
    assert sorted(mo["motor_poles_per_s"]) == pytest.approx(sorted(true["motor"].real), rel=0.10)
    # the DC gain of the fitted structure: steady speed per command
    assert fit["gain"] / np.prod(real) / res_pole["f_hz"] ** 2 / (2 * math.pi) ** 2 == pytest.approx(
        dc_gain(MOTOR), rel=0.05)
    assert fit["fit_percent"] > 80 and fit["zeros"] == []


def test_welch_h1_of_a_noise_free_system_is_its_zoh_response():
    n = 16384
    rng = np.random.default_rng(5)
    p = motor_params(RIG, amplifier_time_constant=2e-3)
    u = rng.standard_normal(n)
    y = simulate_motor(p, u, 1e-3)["theta_dot"]
    sp = welch(u, y[:, None], 1e-3, n_seg=1024)
    s = Structure("motor")
    # the same chain through the structure's ZOH formula: amplifier 500/s, motor poles, no resonance
    # (a unit-gain section at Ω = 10⁶ rad/s, ζ = 0.7: settled within a sample), no delay
    prm = np.r_[np.log([dc_gain(p), 500.0, *(-motor_poles(p)["motor"].real), 1e6, 0.7]), 0.0]
    f = sp.f[5:400]
    G = s.response(prm, 1.0, 1e-3, f)
    H = sp.H[5:400, 0]
    assert np.all(sp.coherence[5:400, 0] > 0.99)
    assert np.allclose(H, G, rtol=0.01)


def test_pole_zero_zoh_equals_state_space_expm():
    h = 1e-3
    f = np.linspace(0.3, 480.0, 97)
    for s, p in ((Structure("motor"), [3.0, 120.0, 250.0, 760.0, 1500.0, 0.05, 3e-4]),
                 (Structure("arm", 2), [5.5, 0.01, 2e-4, 0.0, 0.02, 60.0, 0.03, 0.5, 0.02, 100.0, 0.04])):
        lin = {6} if s.name == "motor" else {2, 3, 7}  # the delay and the arm's zero positions are not logs
        prm = np.array([v if i in lin else math.log(v) for i, v in enumerate(p)])
        secs, g, tau = s.sections(prm)
        A, B, C, _ = _series(secs)
        ref = g * zoh_response(A, B, C, h, f) * np.exp(-2j * np.pi * f * tau)
        assert np.allclose(s.response(prm, 1.0, h, f), ref, rtol=1e-9, atol=0)


def test_arm_prbs_finds_the_hub_free_and_hub_locked_frequencies():
    u = excitation(RIG, "prbs", 20.0, amplitude=0.25, seed=3, hold=0.002)
    rec = simulate(RIG, u, 20.0, ["modal_damping:ratio=0.01"], seed=1)
    res = identify(RIG, rec)
    fit = res["sweep"]["fit"]
    assert fit["structure"] == "arm", fit["structure_rule"]
    f_free, _ = damped_truth(RIG, 0.01, "free")
    modes = fit["arm"]["modes"]
    assert [m["model_mode_free"] for m in modes] == [1, 2]
    for m, ft in zip(modes, f_free):
        assert m["f_free_hz"] == pytest.approx(ft, rel=0.01)
    # the antiresonances are the hub-locked frequencies (2.079, 15.205 Hz)
    assert [m["f_locked_hz"] for m in modes] == pytest.approx([2.0794, 15.205], rel=0.03)
    # the rigid inertia from the lines below the first antiresonance, read off the encoder
    assert fit["arm"]["J_T"] == pytest.approx(0.181935, rel=0.05)
    assert fit["frequencies_from_encoder"] > 0
    ch = res["sweep"]["frf"]["channels"]
    assert set(ch) == {"theta_dot", "theta_rate", "eps1", "eps2", "eps3"}
    assert all(len(ch[c]["coherence"]) == len(res["sweep"]["frf"]["f_hz"]) for c in ch)


def test_a_short_prbs_is_still_told_from_a_motor_below_the_arms_first_zero():
    """10 s: the averaged spectrum's lowest coherent lines (~4 Hz) lie above the first hub-locked
    frequency (2.08 Hz), where an arm's phase has flipped; the rule reads the fine lines below it."""
    u = excitation(RIG, "prbs", 10.0, amplitude=0.25, seed=3, hold=0.002)
    # ζ = 3 % on the released modes (what ratio 0.01 gave when it was defined on the hub-locked ones): the
    # 10 s record's 0.49 Hz lines resolve the 0.57 Hz half-power band of mode 1. At ζ = 1 % (0.19 Hz) the
    # fit misses mode 1 on so short a record; that is the resolution's limit, not this rule's
    rec = simulate(RIG, u, 10.0, ["modal_damping:ratio=0.03"], seed=1)
    fit = identify(RIG, rec)["sweep"]["fit"]
    assert fit["structure"] == "arm", fit["structure_rule"]
    f_free, _ = damped_truth(RIG, 0.03, "free")
    assert [m["f_free_hz"] for m in fit["arm"]["modes"]][:2] == pytest.approx(f_free, rel=0.005)
