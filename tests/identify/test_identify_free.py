"""Free vibration: frequencies within 0.5 %, damping within 15 % of the simulated system's own modes.

Truth (idhelp.damped_truth): the modes of the classically damped system the
simulator integrates — for the released arm the hub-free modes of (M_L, K_L),
each with the simulator's modal ratio as its ζ (the ratio is defined on the
released modes). With the spec's sensor noise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.identify import IdentifyError, identify
from analysis.identify.decay import fit_mode
from analysis.identify.spectral import free_spectrum
from idhelp import RIG, braked, damped_truth, record_from


def _matched(res, f_true):
    out = []
    for md in res["free"]["modes"]:
        j = int(np.argmin(np.abs(np.log(md["f_hz"] / f_true))))
        out.append((md, j))
    return out


@pytest.mark.parametrize("ratio", [0.005, 0.01])
@pytest.mark.parametrize("seed", [1, 2])
def test_released_arm_frequencies_and_damping(free_records, ratio, seed):
    res = identify(RIG, free_records[ratio, seed])
    assert res["method"] == "free" and res["free"]["hub"] == "free"
    f_true, z_true = damped_truth(RIG, ratio, "free")
    got = _matched(res, f_true)
    assert sorted(j for _, j in got) == list(range(len(f_true))), "every simulated mode found, once"
    for md, j in got:
        assert abs(md["f_hz"] / f_true[j] - 1) < 0.005, (md["f_hz"], f_true[j])
        assert abs(md["f_peak_hz"] / f_true[j] - 1) < 0.005, "the interpolated FFT peak alone"
        for key in ("zeta", "zeta_half_power", "zeta_log_decrement"):
            assert abs(md[key] / z_true[j] - 1) < 0.15, (key, md[key], z_true[j])
        assert md["zeta_log_decrement_ci95"] > 0 and md["snr_db"] > 20
    assert res["free"]["resolution_hz"] == pytest.approx(1 / (res["free"]["segment"]["samples"] * 1e-3))


def test_braked_hub_gives_the_clamped_frequencies(locked_record):
    res = identify(RIG, locked_record)
    fr = res["free"]
    assert fr["hub"] == "locked", fr["hub_reason"]
    f_true, z_true = damped_truth(RIG, 0.01, "locked")
    assert np.allclose(z_true, 0.01)  # modal damping is defined on these modes
    got = _matched(res, f_true)
    assert len(got) == 2
    for md, j in got:
        assert md["model_mode"] == j + 1
        assert abs(md["f_hz"] / f_true[j] - 1) < 0.005
        assert abs(md["zeta"] / 0.01 - 1) < 0.15
    assert res["corrections"]["consistent"]
    eff = res["corrections"]["effects"][0]
    assert eff["id"] == "modal_damping" and abs(eff["params"]["ratio"] / 0.01 - 1) < 0.15


def test_fit_is_exact_on_noise_free_damped_sinusoids():
    h, n = 1e-3, 8000
    k = np.arange(n)
    modes = [(3.7, 0.004, [1.0, -0.4]), (21.3, 0.03, [0.3, 0.8]), (58.0, 0.01, [0.05, -0.02])]
    x = np.zeros((n, 2))
    for f, z, amps in modes:
        s = 2 * math.pi * f * z
        fd = f * math.sqrt(1 - z * z)
        x += np.outer(np.exp(-s * k * h) * np.cos(2 * math.pi * fd * k * h + 0.3), amps) * 1e-4
    sp = free_spectrum(k * h, x, ("eps1", "eps2"))
    assert len(sp.modes) == 3
    for md, (f, z, amps) in zip(sp.modes, modes):
        assert md.fit.f_n == pytest.approx(f, rel=1e-5)
        assert md.fit.zeta == pytest.approx(z, rel=1e-3)
        ratio = md.fit.amplitudes[1] / md.fit.amplitudes[0]
        assert ratio == pytest.approx(amps[1] / amps[0], rel=1e-4, abs=1e-6)


def test_white_noise_has_no_modes():
    x = 1e-6 * np.random.default_rng(0).standard_normal((4000, 1))
    with pytest.raises(IdentifyError, match="no mode found"):
        free_spectrum(np.arange(4000) * 1e-3, x, ("eps1",))


def test_fit_finds_nothing_between_modes():
    # a clean 10 Hz mode, searched for in a band around 30 Hz: the optimum leaves the band → None
    k = np.arange(4000)
    x = (1e-4 * np.exp(-0.5 * k * 1e-3) * np.cos(2 * math.pi * 10 * k * 1e-3))[:, None]
    assert fit_mode(x, 1e-3, 30.0, 0.5, 3.0, np.array([1e-14])) is None


def test_pure_noise_record_is_a_clear_error():
    rng = np.random.default_rng(1)
    rec = record_from({"torque": np.zeros(6000), "theta": np.zeros(6000),
                       "theta_dot": 0.15 * rng.standard_normal(6000),
                       "eps1": 1.5e-6 * rng.standard_normal(6000)})
    with pytest.raises(IdentifyError, match="no mode found"):
        identify(RIG, rec)


def test_a_wrong_hub_statement_matches_no_model_mode(locked_record):
    # told the hub was free, the braked arm's 2.08 and 15.2 Hz lie far from the hub-free 9.43 and 25.7 Hz:
    # nothing is matched, so nothing is "corrected" towards the wrong set of modes
    res = identify(RIG, locked_record, hub="free")
    assert res["free"]["hub"] == "free" and res["free"]["hub_reason"] == "as requested"
    assert [m["model_mode"] for m in res["free"]["modes"]] == [None, None]
    assert res["comparison"] == [] and res["corrections"]["proposals"] == []


def test_braked_rig_model_check():
    # the brake is what it claims: the heavy hub's free modes are the clamped ones
    f_free, _ = damped_truth(braked(RIG), 0.0, "free")
    f_lock, _ = damped_truth(RIG, 0.0, "locked")
    assert np.allclose(f_free, f_lock, rtol=1e-5)


def test_a_hub_held_by_a_controller_is_flagged():
    from plant.simulate import simulate

    x0 = np.zeros(7)
    x0[1] = 0.01
    rec = simulate(RIG, lambda k, t, y: -1000.0 * y[0] - 1.0 * y[1], 6.0, ["modal_damping:ratio=0.01"], seed=2, x0=x0)
    res = identify(RIG, rec)
    assert res["method"] == "free" and res["free"]["hub"] == "locked"
    assert any("held by the torque" in w for w in res["warnings"])
