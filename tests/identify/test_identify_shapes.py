"""Mode shapes from the gauges against the model's; the thesis's 25-trial tables."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.identify import identify
from analysis.identify.shapes import mac, thesis_tables
from idhelp import RIG
from plant.thesis import measured_table


def test_braked_arm_shapes_are_the_clamped_model_shapes(locked_record):
    # modal damping on the clamped modes is classical: the measured shapes are real and equal the model's
    res = identify(RIG, locked_record)
    for s in res["free"]["shapes"]:
        assert s["model"] is not None
        meas, model, sd = (np.array(s[k], float) for k in ("measured", "model", "measured_sd"))
        assert np.all(np.abs(meas - model) <= 4 * sd + 2e-3), (meas, model, sd)
        assert s["mac"] > 0.9999
        off_real = np.minimum(np.abs(s["phase_deg"]), 180 - np.abs(s["phase_deg"]))
        assert np.all(off_real <= np.degrees(4 * sd / np.abs(meas)) + 0.2), (off_real, sd)
        assert s["measured"][s["reference_gauge"] - 1] == pytest.approx(1.0)
        c = s["curve"]
        assert len(c["x_m"]) == len(c["curvature"]) == len(c["deflection"])
        assert c["deflection"][-1] == pytest.approx(1.0)


def test_released_arm_shapes_match_the_model(free_records):
    res = identify(RIG, free_records[0.005, 1])
    shapes = res["free"]["shapes"]
    assert [s["model_mode"] for s in shapes] == [1, 2]
    for s in shapes:
        # the hub-free modes of a locked-mode damping matrix are slightly complex: close, not equal
        assert s["mac"] > 0.995
        assert np.allclose(s["measured"], s["model"], atol=0.03)


def test_mac_is_one_for_the_same_shape_and_small_for_orthogonal():
    a = np.array([1.0, 0.5, -0.2])
    assert mac(a, -3 * a) == pytest.approx(1.0)
    assert mac(np.array([1.0, 0.0]), np.array([0.0, 1.0])) == pytest.approx(0.0)


def test_thesis_tables_mean_and_spread_against_the_rig():
    rows = thesis_tables(RIG)
    assert len(rows) == 14
    for r in rows:
        t = measured_table(r["table"])
        assert np.allclose(r["measured_mean"], t.trials.mean(axis=0))
        assert np.allclose(r["measured_std"], t.trials.std(axis=0, ddof=1))
        assert r["n_trials"] == 25 and "trials" not in r
        assert set(r["model"]) == {"clamped-free", "pinned-free"}
        assert len(r["curve"]["xi"]) == len(r["curve"]["theory"]) == len(r["curve"]["model"])
