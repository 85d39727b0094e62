"""The simulation entry point: spec columns, reproducibility, closed loop, SCARA."""

from __future__ import annotations

import numpy as np
import pytest

from plant.errors import InputError
from plant.excitation import excitation
from plant.measurement import check_against_rig, parse_csv
from plant.rig import load_rig
from plant.simulate import Stepper, simulate, simulate_full

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


def test_arm_record_has_the_spec_columns_and_noise_model():
    rec = simulate(ARM, excitation(ARM, "chirp", 2.0), 2.0, seed=1)
    assert list(rec.columns)[:6] == ["torque", "theta", "theta_dot", "eps1", "eps2", "eps3"]
    assert rec.n == 2000 and rec.rate == pytest.approx(1000.0)
    check_against_rig(rec, ARM)
    step = ARM.sensors.encoder_step
    assert np.allclose(rec["theta"] / step, np.round(rec["theta"] / step), atol=1e-6)
    clean = simulate(ARM, excitation(ARM, "chirp", 2.0), 2.0, noise=False)
    assert np.std(rec["theta_dot"] - clean["theta_dot"]) == pytest.approx(0.15, rel=0.1)
    assert np.std(rec["eps1"] - clean["eps1"]) == pytest.approx(1.5e-6, rel=0.1)
    again = parse_csv(rec.to_csv_text())
    assert again["theta"] == pytest.approx(rec["theta"], rel=1e-9)


def test_seeds():
    U = excitation(ARM, "prbs", 1.0)
    a, b, c = (simulate(ARM, U, 1.0, seed=s) for s in (4, 4, 5))
    assert np.array_equal(a["theta_dot"], b["theta_dot"])
    assert not np.array_equal(a["theta_dot"], c["theta_dot"])


def test_closed_loop_callback_equals_open_loop_with_the_same_commands():
    U = excitation(ARM, "pulses", 1.5)
    open_ = simulate_full(ARM, U, 1.5, noise=False)
    seen = []

    def replay(k, t, y):
        seen.append(t)
        return U[k]

    closed = simulate_full(ARM, replay, 1.5, noise=False)
    assert closed.record["theta"] == pytest.approx(open_.record["theta"], abs=1e-13)
    assert seen[1] == pytest.approx(1e-3)


def test_stepper_is_the_drivers_core():
    st = Stepper(ARM, ["hub_viscous_friction:coefficient=0.1"], rng=np.random.default_rng(0), noise=False)
    for _ in range(100):
        y = st.measure()
        st.apply(0.1)
    assert y.shape == (5,) and st.k == 100 and st.t == pytest.approx(0.1)
    assert y[0] > 0  # the hub turned under the torque


def test_scara_record():
    rec = simulate(SCARA, excitation(SCARA, "chirp", 1.0), 1.0, seed=2)
    assert list(rec.columns) == ["tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot"]
    check_against_rig(rec, SCARA)
    assert np.abs(rec["d3"] - 0.25).max() < 1e-3  # f3 carries m3 g: the quill floats


def test_bad_inputs():
    with pytest.raises(InputError, match="expected 1000 samples"):
        simulate(ARM, np.zeros(10), 1.0)
    with pytest.raises(InputError, match="finite"):
        simulate(ARM, np.full(1000, np.nan), 1.0)
    with pytest.raises(InputError, match="shorter than one sample"):
        simulate(ARM, None, 1e-5)
