"""Rig-file corrections: a wrong tip mass is found and proposed; a right rig file gets none."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.identify import identify
from analysis.identify.corrections import Observation, damping_effect, predict, propose
from idhelp import RIG, braked, damped_truth, doublet
from plant.flexarm.model import arm_model
from plant.rig import with_values
from plant.simulate import simulate


def test_default_rig_needs_no_correction(free_records):
    res = identify(RIG, free_records[0.01, 1])
    cor = res["corrections"]
    assert cor["consistent"] and cor["proposals"] == []
    assert all(abs(c["error_percent"]) < 0.5 for c in res["comparison"])


def test_heavier_tip_is_found_from_the_released_arm():
    truth = with_values(RIG, {"tip.mass": 0.13})
    rec = simulate(truth, doublet(), 20.0, ["modal_damping:ratio=0.01"], seed=8)
    res = identify(RIG, rec)
    best = res["corrections"]["proposals"][0]
    assert list(best["updates"]) == ["tip.mass"]
    assert best["updates"]["tip.mass"] == pytest.approx(0.13, rel=0.03)
    assert best["chi2"] < res["corrections"]["chi2_nominal"] / 100
    assert best["text"].startswith("tip.mass 0.1 → 0.1")
    new = with_values(RIG, best["updates"])  # usable as it is
    assert predict(new, [Observation("f_free", 1.0, 0.0, 1)])[0] == pytest.approx(
        res["comparison"][0]["measured"], rel=0.003)


def test_heavier_tip_is_found_from_the_braked_arm():
    # the example: the first clamped frequency 2.08 Hz falls with a 0.13 kg tip
    truth = braked(with_values(RIG, {"tip.mass": 0.13}))
    x0 = np.zeros(7)
    x0[1], x0[2] = 0.01, 0.001
    rec = simulate(truth, None, 20.0, ["modal_damping:ratio=0.01"], seed=9, x0=x0)
    res = identify(RIG, rec)
    assert res["free"]["hub"] == "locked"
    best = res["corrections"]["proposals"][0]
    assert best["updates"]["tip.mass"] == pytest.approx(0.13, rel=0.03)
    assert "(hub locked)" in best["text"] and "2.079 →" in best["text"]


def test_proposal_fits_two_keys_only_when_one_does_not_explain():
    from plant.flexarm.exact import exact_frequencies_hz
    truth = with_values(RIG, {"tip.mass": 0.12, "arm.youngs_modulus": 72e9})
    obs = ([Observation("f_free", f, 1e-3, k + 1) for k, f in enumerate(exact_frequencies_hz(truth, 2, "free"))]
           + [Observation("f_locked", f, 1e-3, k + 1) for k, f in enumerate(exact_frequencies_hz(truth, 2, "locked"))])
    out = propose(RIG, obs)
    best = out["proposals"][0]
    assert set(best["updates"]) == {"tip.mass", "arm.youngs_modulus"}
    assert best["updates"]["tip.mass"] == pytest.approx(0.12, rel=0.01)
    assert best["updates"]["arm.youngs_modulus"] == pytest.approx(72e9, rel=0.01)


@pytest.mark.parametrize("hub", ["free", "locked"])
def test_damping_effect_inverts_the_simulators_modal_damping(hub):
    f, z = damped_truth(RIG, 0.007, hub)
    eff = damping_effect(arm_model(RIG), hub, [1, 2], list(z))
    assert eff["params"]["ratio"] == pytest.approx(0.007, rel=1e-3)
