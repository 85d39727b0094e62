"""The open-loop torque programme (``open-loop``): the plant's excitations played in the loop,
a centring spring that keeps the hub in its limits without biasing the sweep, clear refusals."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import make_controller
from plant.errors import InputError
from plant.excitation import excitation
from plant.flexarm.model import arm_model
from plant.rig import load_rig
from plant.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "identify"))
from idhelp import damped_truth  # noqa: E402

ARM = load_rig("flexarm-default")


def test_without_centring_it_plays_the_plants_excitation_sample_for_sample_then_rests():
    ctl = make_controller("open-loop", ARM, gains={"signal": "prbs", "amplitude": 0.25, "hold": 0.002,
                                                   "seed": 3, "duration": 2.0, "centre_bandwidth": 0})
    ref = excitation(ARM, "prbs", 2.0, amplitude=0.25, seed=3, hold=0.002)
    y = np.array([0.3, -1.0, 1e-4, 0.0, -1e-4])
    u = np.array([ctl.step(y, np.array([0.0])) for _ in range(2500)])
    np.testing.assert_array_equal(u[:2000], ref)
    assert np.all(u[2000:] == 0.0) and not ctl.playing
    g = ctl.gains()
    assert g["samples"] == 2000 and g["played"] == 2000 and g["amplitude"] == 0.25 and g["kp"] == 0.0


def test_default_chirp_amplitude_is_the_excitations():
    ctl = make_controller("open-loop", ARM)
    assert ctl.gains()["signal"] == "chirp"
    assert ctl.amplitude == pytest.approx(0.01 * ARM.motor.peak_torque, rel=1e-3)


def test_the_centring_loop_is_stable_and_slow():
    ctl = make_controller("open-loop", ARM)
    p = np.array([complex(*z) for z in ctl.gains()["poles"]])
    assert np.all(p.real < 0)
    osc = p[p.imag > 0]                                               # the hub on its spring
    assert len(osc) == 1 and abs(osc[0]) < np.pi * ctl.settings["f0"]   # well below the sweep's lowest frequency
    assert -osc[0].real / abs(osc[0]) > 0.3                            # and not ringing


def test_a_prbs_through_the_loop_identifies_the_hub_free_modes():
    """The experiment the characterise page runs: PRBS with the centring spring on the simulated rig."""
    ctl = make_controller("open-loop", ARM, gains={"signal": "prbs", "amplitude": 0.25, "hold": 0.002,
                                                   "duration": 20.0})
    rec = simulate(ARM, lambda k, t, y: ctl.step(y, np.array([0.0])), 20.5, ["modal_damping:ratio=0.01"], seed=1)
    theta = np.asarray(rec.columns["theta"])
    assert np.max(np.abs(theta)) < 0.5                                # the spring kept the hub near 0
    from analysis.identify import identify

    res = identify(ARM, rec)
    assert res["method"] == "sweep"
    modes = res["sweep"]["fit"]["arm"]["modes"]
    f_free, _ = damped_truth(ARM, 0.01, "free")
    for m, ft in zip(modes, f_free):
        assert m["f_free_hz"] == pytest.approx(ft, rel=0.005)
    assert res["sweep"]["fit"]["arm"]["J_T"] == pytest.approx(arm_model(ARM).J_T, rel=0.05)


def test_switching_from_pd_to_the_programme_carries_the_torque_over():
    pd = make_controller("pd", ARM)
    y = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    u_pd = pd.step(y, np.array([0.2]))
    ol = make_controller("open-loop", ARM, gains={"signal": "zero", "duration": 1.0})
    ol.transfer_state(pd)
    assert ol.step(y, np.array([0.2])) == pytest.approx(u_pd, rel=0.02)


@pytest.mark.parametrize("gains, words", [
    ({"signal": "sine"}, "gains.signal = 'sine': must be one of chirp, prbs, pulses, step, zero"),
    ({"f1": 900.0}, "gains.f1 = 900.0: must lie above f0 = 0.5 Hz and at most the Nyquist frequency 500 Hz"),
    ({"amplitude": 9.0}, "gains.amplitude = 9.0: must be at most the motor's peak torque 5.08 N m"),
    ({"duration": -1}, "gains.duration = -1: must be a finite number > 0"),
    ({"duration": 1e4}, "gains.duration = 10000.0: must be at most 600 s"),
    ({"hold": 1e-4}, "gains.hold = 0.0001: must be at least one sample period 0.001 s"),
    ({"centre_bandwidth": 10.0}, "must stay below the sweep's lowest frequency"),
    ({"gain": 1.0}, "gains.gain: unknown key; expected one of signal, amplitude"),
])
def test_bad_programmes_are_refused_in_words(gains, words):
    with pytest.raises(InputError) as e:
        make_controller("open-loop", ARM, gains=gains)
    assert words in str(e.value)
