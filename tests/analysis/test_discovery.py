"""Discovery on records with hidden effects (issue 3, "Must show").

Records come from two generators: armlab's own plant (``plant.simulate``) with
the effect injected, and an independent finite-element arm (``fe_arm``: a
finer beam, linear, its own smooth friction law, its own delay and noise),
so the analysis is tested on data from a model richer than its nominal one.
Parameters, excitations (open- and closed-loop), noise levels and seeds
vary across the cases.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.api import analyze
from plant.excitation import excitation
from plant.rig import load_rig, with_values
from plant.simulate import simulate

sys.path.insert(0, str(Path(__file__).parent))
from fe_arm import FEArm  # noqa: E402
from verdict_corpus import scara_track  # noqa: E402 (shared with the verdict corpus)

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")
NOISY = with_values(ARM, {"sensors.tach_noise": 0.3, "sensors.strain_noise": 3e-6})
PEAK = ARM.motor.peak_torque


def _clip(u):
    return float(np.clip(u, -PEAK, PEAK))


def bang(k, t, y):  # bang-bang setpoint, stiff PD: excites the higher modes
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return _clip(4.0 * (ref - y[0]) - 0.6 * y[1])


def smooth(k, t, y):  # smooth tracking
    ref = 0.6 * np.sin(2 * np.pi * 0.2 * t) + 0.3 * np.sin(2 * np.pi * 0.53 * t)
    return _clip(6.0 * (ref - y[0]) - 0.8 * y[1])


def wide(k, t, y):  # a slow sweep over more than a radian (tilt needs range in θ)
    ref = 1.2 * np.sin(2 * np.pi * 0.15 * t)
    return _clip(5.0 * (ref - y[0]) - 0.8 * y[1])


def steps(k, t, y):  # setpoint steps, softer PD
    ref = [0.0, 1.0, 0.3, -0.5, 0.8, 0.0][int(t / 2.0) % 6]
    return _clip(3.0 * (ref - y[0]) - 0.5 * y[1])


def _open(name, seed, amplitude=None):
    return excitation(ARM, name, 8.0, amplitude=amplitude, seed=seed)


_CACHE: dict = {}


def run(key, rig, inputs, effects=(), duration=8.0, seed=0, gen_rig=None):
    if key not in _CACHE:
        rec = simulate(gen_rig or rig, inputs, duration, list(effects), seed=seed)
        _CACHE[key] = analyze(rig, rec).to_json()
    return _CACHE[key]


def _param(out, effect, name):
    for e in out["effects"]:
        if e["effect"] == effect:
            return e["params"][name]
    for c in out["candidates"]:
        if c["effect"] == effect:
            return c["params"][name]
    raise AssertionError(f"{effect} not in the result")


SINGLE = [
    # (effect, truth, generator, param, true value)
    ("hub_coulomb_friction", "hub_coulomb_friction:torque=0.035", ("bang", 1), "torque", 0.035),
    ("hub_viscous_friction", "hub_viscous_friction:coefficient=0.06", ("smooth", 2), "coefficient", 0.06),
    ("modal_damping", "modal_damping:ratio=0.015", ("pulses", 3), "ratio", 0.015),
    ("extra_mode", "extra_mode:count=1", ("bang", 4), "count", 1),
    ("tip_payload", "tip_payload:mass=0.05", ("steps", 5), "mass", 0.05),
    ("amplifier_lag", "amplifier_lag:time_constant=0.006", ("prbs", 6), "time_constant", 0.006),
    ("torque_saturation", "torque_saturation:limit=1.2", ("bang", 7), "limit", 1.2),
    ("sensor_delay", "sensor_delay:delay=0.005", ("smooth", 8), "delay", 0.005),
    ("gauge_offset", "gauge_offset:offsets=[3e-5;-1e-5;2e-5]", ("steps", 9), "offsets", [3e-5, -1e-5, 2e-5]),
    ("base_tilt", "base_tilt:angle=0.04", ("wide", 10), "angle", 0.04),
    ("hub_compliance", "hub_compliance:stiffness=200", ("pulses", 11), "stiffness", 200.0),
    ("backlash", "backlash:width=0.008", ("chirp", 12), "width", 0.008),
]
CONTROLLERS = {"bang": bang, "smooth": smooth, "wide": wide, "steps": steps}


def _inputs(gen):
    name, seed = gen
    if name in CONTROLLERS:
        return CONTROLLERS[name]
    amp = 0.3 if name == "chirp" else None  # the backlash needs torque reversals with some force
    return _open(name, seed, amp)


@pytest.mark.slow
@pytest.mark.parametrize("effect,truth,gen,param,value", SINGLE, ids=[s[0] for s in SINGLE])
def test_each_arm_effect_is_named_first(effect, truth, gen, param, value):
    rig = NOISY if effect in ("hub_viscous_friction", "tip_payload") else ARM  # noisier sensors for some
    out = run(("single", effect), ARM, _inputs(gen), [truth], seed=gen[1], gen_rig=rig)
    assert out["candidates"][0]["effect"] == effect
    assert out["verdict"][:1] == [effect]
    got = _param(out, effect, param)
    if isinstance(value, list):
        assert np.allclose(got, value, rtol=0.25, atol=0.25 * max(abs(v) for v in value))
    else:
        assert got == pytest.approx(value, rel=0.25)
    assert out["final"]["cost"] < 0.5 * out["baseline"]["cost"]


SCARA_SINGLE = [
    ("joint_viscous_friction", "joint_viscous_friction:coefficients=[8;3;20]", "coefficients", [8, 3, 20]),
    ("joint_coulomb_friction", "joint_coulomb_friction:torques=[4;2;6]", "torques", [4, 2, 6]),
    ("payload", "payload:mass=1.5", "mass", 1.5),
    ("sensor_delay", "sensor_delay:delay=0.006", "delay", 0.006),
]


@pytest.mark.slow
@pytest.mark.parametrize("effect,truth,param,value", SCARA_SINGLE, ids=[s[0] for s in SCARA_SINGLE])
def test_each_scara_effect_is_named_first(effect, truth, param, value):
    out = run(("scara", effect), SCARA, scara_track, [truth], seed=20 + len(effect))
    assert out["candidates"][0]["effect"] == effect and out["verdict"][:1] == [effect]
    got = _param(out, effect, param)
    assert np.allclose(got, value, rtol=0.25)


PAIRS = [
    (("hub_coulomb_friction:torque=0.04", "modal_damping:ratio=0.01"), "bang", 31),
    (("sensor_delay:delay=0.004", "gauge_offset:offsets=[2e-5;2e-5;-1e-5]"), "steps", 32),
    (("tip_payload:mass=0.04", "hub_viscous_friction:coefficient=0.05"), "smooth", 33),
]


@pytest.mark.slow
@pytest.mark.parametrize("truth,ctrl,seed", PAIRS, ids=["+".join(t.split(":")[0] for t in p[0]) for p in PAIRS])
def test_two_effects_are_both_named(truth, ctrl, seed):
    out = run(("pair",) + truth, ARM, CONTROLLERS[ctrl], truth, seed=seed)
    assert set(out["verdict"]) == {t.split(":")[0] for t in truth}
    assert [s["step"] for s in out["ladder"]][0] == "nominal"
    fits = [s["fit_percent"] for s in out["ladder"]]
    assert fits == sorted(fits)  # every step of the ladder helps


@pytest.mark.slow
def test_two_scara_effects():
    out = run(("scara-pair",), SCARA, scara_track, ["joint_coulomb_friction:torques=[3;1;4]", "payload:mass=1.0"],
              seed=41)
    assert set(out["verdict"]) == {"joint_coulomb_friction", "payload"}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["own-bang", "own-prbs-noisy", "scara", "fe-smooth", "fe-smooth-noisy"])
def test_no_hidden_effect_gives_an_empty_verdict(case):
    if case == "own-bang":
        out = run(("none", case), ARM, bang, seed=51)
    elif case == "own-prbs-noisy":
        out = run(("none", case), ARM, _open("prbs", 52), seed=52, gen_rig=NOISY)
    elif case == "scara":
        out = run(("none", case), SCARA, scara_track, seed=53)
    else:
        rec = FEArm(ARM).simulate(smooth, 8.0, seed=54, noise_scale=2.0 if case.endswith("noisy") else 1.0)
        out = analyze(ARM, rec).to_json()
    assert out["verdict"] == [], out["candidates"][0]
    assert not any(c["significant"] for c in out["candidates"])


@pytest.mark.slow
def test_finer_beam_hit_by_torque_steps_shows_its_higher_modes_and_nothing_else():
    """A real beam has modes beyond any truncation. Setpoint steps through a stiff PD put torque
    jumps of several N m on the hub, which ring the finer beam's third and higher modes well above
    the gauge noise: the analysis reports exactly that (modes beyond the model) and no physical
    effect, because there is none."""
    rec = FEArm(ARM).simulate(steps, 8.0, seed=54, colored=True)
    out = analyze(ARM, rec).to_json()
    assert out["verdict"] == ["extra_mode"]
    assert "no combination of the model's 2 mode" in out["candidates"][0]["explanation"]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["coulomb", "viscous", "offsets"])
def test_hidden_effect_in_a_finer_independent_model(kind):
    """The FE arm (24 elements, linear, tanh friction) with a hidden effect: named first, within 25 %."""
    fe = FEArm(ARM)
    kw = {"coulomb": dict(coulomb=0.05), "viscous": dict(viscous=0.04),
          "offsets": dict(offsets=[2e-5, 0.0, -1.5e-5])}[kind]
    rec = fe.simulate(smooth if kind != "offsets" else steps, 8.0, seed=60, **kw)
    out = analyze(ARM, rec).to_json()
    effect = {"coulomb": "hub_coulomb_friction", "viscous": "hub_viscous_friction", "offsets": "gauge_offset"}[kind]
    assert out["verdict"][:1] == [effect]
    if kind == "coulomb":
        assert _param(out, effect, "torque") == pytest.approx(0.05, rel=0.25)
    elif kind == "viscous":
        assert _param(out, effect, "coefficient") == pytest.approx(0.04, rel=0.25)
    else:
        assert np.allclose(_param(out, effect, "offsets"), [2e-5, 0.0, -1.5e-5], atol=5e-6)


def test_finer_model_frequencies_are_the_exact_hub_free_ones():
    """Sanity of the independent generator: its modes are the exact ones of physics-notes §2."""
    assert FEArm(ARM).frequencies_hz()[:3] == pytest.approx([9.4232, 25.1454, 49.5986], rel=2e-4)


@pytest.mark.slow
def test_two_effects_under_open_loop_pulses():
    """Regression: strong hidden effects once made the linear structure look better, and with it a
    sensor delay passed for an amplifier lag; the structure must not follow the effects."""
    out = run(("pair-open",), ARM, excitation(ARM, "pulses", 12.0, seed=4), ["hub_coulomb_friction:torque=0.05", "sensor_delay:delay=0.003"],
              duration=12.0, seed=4)
    assert set(out["verdict"]) == {"hub_coulomb_friction", "sensor_delay"}
    assert _param(out, "sensor_delay", "delay") == pytest.approx(0.003, rel=0.1)
    assert [s for s in out["model"]["structure"] if s["chosen"]][0]["terms"] == "consistent"


@pytest.mark.slow
@pytest.mark.parametrize("controller,truth,param,value", [
    ("lqr", "amplifier_lag:time_constant=0.005", "time_constant", 0.005),
    ("lqr-kalman", "hub_viscous_friction:coefficient=0.05", "coefficient", 0.05),
])
def test_hidden_effect_under_the_lqr_controllers(controller, truth, param, value):
    """Other controllers: the LQR with an observer or a Kalman filter in the loop (controllers package)."""
    from armlab.plant_cli import closed_loop

    effect = truth.split(":")[0]
    ctl = closed_loop(ARM, "closed-steps", controller, 0.6, seed=70)
    out = run(("lqr", controller), ARM, ctl, [truth], seed=71)
    assert out["verdict"][:1] == [effect]
    assert _param(out, effect, param) == pytest.approx(value, rel=0.25)


def test_a_theta_already_within_its_relevance_floor_does_not_admit_a_second_effect():
    """A base tilt under a wide sweep: after the tilt, θ is predicted to ~0.1 % of its spread; measured
    against the encoder's quantisation (50× smaller) that looked 'far above its noise', and a 7 g tip
    payload that only tuned the predictor was added (found by a randomised run, seed 813)."""
    out = run(("tilt-relevance",), ARM, wide, ["base_tilt:angle=0.04889"], seed=813)
    assert out["verdict"] == ["base_tilt"]
    assert _param(out, "base_tilt", "angle") == pytest.approx(0.04889, rel=0.1)


def test_a_stand_in_that_collapses_once_the_real_effect_is_in_is_dropped():
    """A 7 ms sensor delay under smooth PD tracking: an amplifier lag of 6.8 ms explains most of it
    alone and is added first; with the delay in, it shrinks to 44 µs. The verdict is the delay."""
    out = run(("delay-standin",), ARM, smooth, ["sensor_delay:delay=0.007069"], seed=824)
    assert out["verdict"] == ["sensor_delay"]
    assert _param(out, "sensor_delay", "delay") == pytest.approx(0.007069, rel=0.05)


@pytest.mark.parametrize("stiffness,gen,seed", [(249.4, "bang", 920), (317.8, "steps", 293)])
def test_a_compliant_drive_under_a_stiff_loop_rings_above_the_tachometers_noise(stiffness, gen, seed):
    """Under PD the θ̇ residual's power rises towards Nyquist (tachometer noise fed back); the rotor's
    ringing (178 Hz at k = 249 N m/rad) is found by its prominence, not its height — the tallest bins
    at 499 Hz once gave a start of k ≈ 1966 and the verdict went to backlash (randomised sweep)."""
    out = run(("compliance-loop", seed), ARM, CONTROLLERS[gen], [f"hub_compliance:stiffness={stiffness}"], seed=seed)
    assert out["verdict"] == ["hub_compliance"]
    assert _param(out, "hub_compliance", "stiffness") == pytest.approx(stiffness, rel=0.05)


def test_friction_in_a_finer_beam_under_lqr_is_named_before_its_higher_modes():
    """The FE arm under LQR setpoint steps: the loop's torque transients ring its third mode, which
    removes more error than the hub's Coulomb friction and was added first; the finding is the
    friction, the modes beyond the model come after it (randomised sweep, seed 504)."""
    from controllers import make_controller

    ctl = make_controller("lqr", ARM)
    levels = np.random.default_rng(504).uniform(-0.8, 0.8, 16)
    first = [True]

    def lqr_steps(k, t, y):
        if first[0]:
            ctl.reset(y)
            first[0] = False
        return ctl.step(y, np.array([levels[int(t / 1.5) % 16]]))

    rec = FEArm(ARM).simulate(lqr_steps, 8.0, seed=504, coulomb=0.0372)
    out = analyze(ARM, rec).to_json()
    assert out["verdict"][0] == "hub_coulomb_friction"
    assert set(out["verdict"]) <= {"hub_coulomb_friction", "extra_mode"}
    assert _param(out, "hub_coulomb_friction", "torque") == pytest.approx(0.0372, rel=0.25)
    assert [s["step"] for s in out["ladder"]][:2] == ["nominal", "hub_coulomb_friction"]


def test_nothing_hidden_under_computed_torque_gives_an_empty_scara_verdict():
    """Computed-torque setpoint steps on the SCARA, nothing hidden: the quill's prediction is already
    within 0.2 % of its spread, and 8 mN m of 'joint Coulomb friction' trimmed it by half; an effect
    under 2 % of a clearly visible size is not a finding (randomised sweep, seed 614)."""
    from armlab.plant_cli import closed_loop

    out = run(("scara-ct-none",), SCARA, closed_loop(SCARA, "closed-steps", "computed-torque", None, 614), seed=614)
    assert out["verdict"] == []
    assert not any(c["significant"] for c in out["candidates"])
