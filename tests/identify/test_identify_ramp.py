"""Slow torque ramp: J_T within 5 %, Coulomb friction within 15 %, with honest intervals."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.identify import IdentifyError, identify
from analysis.identify.ramp import gaussian_kernels, ramp_fit
from idhelp import RIG, N, ramp_torque
from plant.flexarm.model import arm_model
from plant.rig import with_values
from plant.simulate import simulate


def test_ramp_recovers_inertia_and_friction(ramp_record):
    res = identify(RIG, ramp_record)
    assert res["method"] == "ramp", res["method_reason"]
    p = res["ramp"]["parameters"]
    J_T = arm_model(RIG).J_T  # the rigid inertia of the simulated arm (physics-notes (1.5))
    assert p["J_T"]["value"] == pytest.approx(J_T, rel=0.05)
    assert p["coulomb"]["value"] == pytest.approx(0.05, rel=0.15)
    assert p["viscous"]["value"] == pytest.approx(0.02, rel=0.20)
    assert abs(p["offset"]["value"]) < 0.005
    assert all(v["ci95"] > 0 for v in p.values())
    assert res["ramp"]["hub_inertia"] == pytest.approx(RIG.hub.inertia, abs=0.05 * J_T)
    ids = {e["id"] for e in res["corrections"]["effects"]}
    assert ids == {"hub_coulomb_friction", "hub_viscous_friction"}
    assert res["corrections"]["consistent"]


def test_ramp_sees_a_heavier_hub_and_proposes_it():
    truth = with_values(RIG, {"hub.inertia": 0.01})
    rec = simulate(truth, ramp_torque(), 20.0, ["hub_coulomb_friction:torque=0.08"], seed=6)
    res = identify(RIG, rec)
    J_true = arm_model(truth).J_T
    assert res["ramp"]["parameters"]["J_T"]["value"] == pytest.approx(J_true, rel=0.05)
    assert res["ramp"]["parameters"]["coulomb"]["value"] == pytest.approx(0.08, rel=0.15)
    keys = [next(iter(p["updates"])) for p in res["corrections"]["proposals"]]
    assert "hub.inertia" in keys
    # J_T alone cannot tell a heavier hub from a heavier tip: the note says what would
    assert "tell them apart" in res["corrections"]["note"]


def test_kernels_have_exact_moments():
    F, F1, F2 = gaussian_kernels(0.05, 1e-3)
    tau = (np.arange(len(F)) - len(F) // 2) * 1e-3
    assert F.sum() == pytest.approx(1.0)
    assert F1.sum() == pytest.approx(0.0, abs=1e-12) and tau @ F1 == pytest.approx(-1.0)
    assert F2.sum() == pytest.approx(0.0, abs=1e-9) and (tau**2) @ F2 == pytest.approx(2.0)
    # so the smoothed second derivative of a quadratic is exact, however far from the origin
    t = np.arange(2000) * 1e-3
    x = 3.0 + 40.0 * t + 0.7 * t**2
    a = np.convolve(x, F2, mode="same")[300:-300]
    assert np.allclose(a, 1.4, atol=1e-6)


def test_a_ramp_in_one_direction_is_refused():
    t = np.arange(N) / 1000.0
    u = 0.25 * np.minimum(t / 10.0, 1.0)  # up, never negative
    rec = simulate(RIG, u, 20.0, ["hub_coulomb_friction:torque=0.05"], seed=7)
    with pytest.raises(IdentifyError, match="both directions"):
        ramp_fit(rec.t, rec["torque"], rec["theta"], 9.43)
