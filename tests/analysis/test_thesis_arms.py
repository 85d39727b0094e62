"""The thesis's mode-shape tables against their own arms (issue 14).

Each thesis table belongs to one of its heavy-hub arms; the user's light-hub rig is another arm. The
fit of an arm's ratios (η, μ) is checked by recovery from tables made with known ratios, and the thesis's
own tables are judged against their own arm, point 2 in standard errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from analysis.modeshapes import NOTE, _own_shape, compare, fit_arm, own_arm, thesis_arm
from plant.rig import load_rig
from plant.thesis import MeasuredTable, measured_tables

RIG = load_rig("flexarm-default")


def synthetic(eta: float, mu: float, sd: float = 0.01, seed: int = 0) -> list[MeasuredTable]:
    """The thin arm's four tables made by the model with known ratios, 25 noisy trials each."""
    rng = np.random.default_rng(seed)
    out = []
    for t in measured_tables():
        if t.arm != "thin":
            continue
        exact = _own_shape(t, eta, mu if t.tip else 0.0)
        trials = np.tile(exact, (25, 1))
        trials[:, 1] += rng.normal(0.0, sd, 25)
        out.append(MeasuredTable(t.name, t.arm, t.tip, t.mode, t.xi, trials, t.theory_table))
    return out


@pytest.mark.parametrize("eta, mu", [(0.5, 0.3), (3.0, 0.15)])
def test_the_ratios_are_recovered_from_tables_made_with_them(eta, mu):
    a = fit_arm(synthetic(eta, mu))
    assert abs(np.log(a["eta"] / eta)) < 3 * a["eta_sd"] / a["eta"] + 0.05
    assert abs(a["mu"] - mu) < 3 * a["mu_sd"] + 0.01
    assert a["eta_sd"] > 0 and a["mu_sd"] > 0


def test_each_table_is_judged_against_its_own_arm():
    arms = {a: thesis_arm(a) for a in ("thick", "thin", "double_thin")}
    assert all(v["eta"] > 1.0 for v in arms.values()), "the thesis's arms have heavy hubs"
    assert arms["thick"]["tables"] == ["B01", "B02", "B03", "B08", "B09", "B10"]
    own = {t.name: own_arm(t.name, arms) for t in measured_tables()}
    # B14 (double-thin arm, tip mass, mode 2) sits on its own arm; against the light-hub rig it misses by
    # tens of standard errors
    assert abs(own["B14"]["z_point2"]) < 3 and not own["B14"]["flagged"]
    b14 = compare("B14", RIG)
    se = max(b14["measured_std"][1] / 5.0, 1e-4)
    assert abs(b14["model"]["pinned-free"]["error"][1]) / se > 10
    # the flag is the z-score's, both ways
    assert all(o["flagged"] == (abs(o["z_point2"]) > 3) for o in own.values())
    assert compare("B01")["own_arm"]["note"] == NOTE and "cannot tell" in NOTE
