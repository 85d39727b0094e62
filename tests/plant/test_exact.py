"""The exact continuum references (plant/flexarm/exact.py) against closed forms and an independent FE beam.

References that share no code with the product: the classical roots of
1 + cos β cosh β = 0 and tan β = tanh β (physics-notes §3), the rig's roots
of (2.3)/(2.4) tabulated in physics-notes §2, and the Hermite-cubic FE arm of
tests/analysis/fe_arm.py (its own matrices, eigenvalues of its state matrix).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from plant.flexarm.exact import exact_curvature, exact_frequencies_hz, frequency_roots
from plant.flexarm.model import arm_model, system_frequencies_hz
from plant.flexarm.structure import nominal_structure
from plant.rig import load_rig, with_values

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
from fe_arm import FEArm  # noqa: E402

RIG = load_rig("flexarm-default")


def test_classical_closed_forms():
    # cantilever: 1 + cos cosh = 0; pinned-free (η = μ = j = 0): tan β = tanh β
    assert frequency_roots(4, 0.0, 0.0, None) == pytest.approx([1.875104, 4.694091, 7.854757, 10.995541], abs=1e-6)
    assert frequency_roots(4, 0.0, 0.0, 0.0) == pytest.approx([3.926602, 7.068583, 10.210176, 13.351769], abs=1e-6)
    b = frequency_roots(3, 0.0, 0.0, 0.0)
    assert np.tan(b) == pytest.approx(np.tanh(b), abs=1e-10)
    # a hub of infinite inertia is a clamp
    assert frequency_roots(3, 0.3, 1e-4, 1e9) == pytest.approx(frequency_roots(3, 0.3, 1e-4, None), rel=1e-7)


def test_rig_roots_match_physics_notes_table():
    mu, j, eta = 0.274348, 6.7740e-5, 0.0084675
    assert frequency_roots(4, mu, j, None) == pytest.approx([1.554769, 4.204293, 7.249131, 10.309358], abs=2e-6)
    assert frequency_roots(4, mu, j, eta) == pytest.approx([3.309742, 5.406611, 7.593300, 10.422325], abs=5e-6)
    assert exact_frequencies_hz(RIG, 3, "free") == pytest.approx([9.4232, 25.1454, 49.5986], abs=1e-4)
    assert exact_frequencies_hz(RIG, 3, "locked") == pytest.approx([2.0794, 15.205, 45.204], abs=1e-3)


@pytest.mark.parametrize("updates", [{}, {"hub.inertia": 0.05, "tip.mass": 0.0, "tip.inertia": 0.0},
                                     {"hub.inertia": 0.3, "tip.mass": 0.4, "tip.inertia": 3e-4},
                                     {"arm.length": 0.6, "arm.thickness": 0.005, "tip.mass": 0.02}])
def test_against_an_independent_fe_beam(updates):
    rig = with_values(RIG, updates)
    fe_free = FEArm(rig, n_el=48).frequencies_hz()[:4]
    fe_locked = FEArm(with_values(rig, {"hub.inertia": 1e6}), n_el=48).frequencies_hz()[:4]
    assert exact_frequencies_hz(rig, 4, "free") == pytest.approx(fe_free, rel=1e-5)
    assert exact_frequencies_hz(rig, 4, "locked") == pytest.approx(fe_locked, rel=1e-5)
    # hub-free curvature shapes at the gauges, the FE's eigenvectors through its own strain rows
    fe = FEArm(rig, n_el=48)
    lam, V = np.linalg.eig(fe.A)
    keep = [i for i in np.argsort(np.abs(lam.imag)) if lam[i].imag > 1.0][:3]
    ex = exact_curvature(rig, 3, rig.gauges.positions)
    for k, i in enumerate(keep):
        v = fe.C_eps @ V[:, i]
        v = (v / v[np.argmax(np.abs(v))]).real
        assert ex[k] == pytest.approx(v, abs=2e-3)


@pytest.mark.parametrize("updates", [{}, {"hub.inertia": 0.05}, {"tip.mass": 0.4, "tip.inertia": 3e-4}])
def test_default_structure_is_exact_for_the_hub_free_modes(updates):
    """The chosen default (pinned-free) is within 0.1 % — in fact 1e-6 — of the continuum; 2 clamped modes are not."""
    rig = with_values(RIG, updates)
    assert nominal_structure(rig).boundary == "pinned-free"
    n = rig.model.modes
    exact = exact_frequencies_hz(rig, n)
    assert system_frequencies_hz(arm_model(rig)) == pytest.approx(exact, rel=1e-6)
    if not updates:
        clamped = system_frequencies_hz(arm_model(rig, boundary="clamped-free"))
        assert clamped[1] / exact[1] - 1 == pytest.approx(0.02297, abs=2e-4)  # 25.72 against 25.145 Hz
