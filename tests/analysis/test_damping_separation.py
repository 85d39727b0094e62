"""Hub viscous friction and structural damping told apart by their signatures (issue 14).

Viscous friction at the hub brakes the rigid rotation and, through the coupling, the released modes by
amounts set by the hub's share of each mode; modal damping leaves the rigid rotation alone and gives
every released mode the same ζ. One PRBS record of each, and one of both: the analysis names exactly
what is in the record, each at its value.
"""

from __future__ import annotations

import pytest

from analysis.api import analyze
from plant.excitation import excitation
from plant.rig import load_rig
from plant.simulate import simulate

ARM = load_rig("flexarm-default")
VISCOUS = "hub_viscous_friction:coefficient=0.01"
MODAL = "modal_damping:ratio=0.01"


@pytest.mark.parametrize("effects, want", [
    ([VISCOUS], {"hub_viscous_friction": ("coefficient", 0.01)}),
    ([MODAL], {"modal_damping": ("ratio", 0.01)}),
    ([VISCOUS, MODAL], {"hub_viscous_friction": ("coefficient", 0.01), "modal_damping": ("ratio", 0.01)}),
], ids=["viscous", "modal", "both"])
def test_viscous_friction_and_modal_damping_are_told_apart(effects, want):
    u = excitation(ARM, "prbs", 12.0, amplitude=0.3, seed=5, hold=0.02)
    out = analyze(ARM, simulate(ARM, u, 12.0, effects, seed=2)).to_json()
    found = {e["effect"]: e["params"] for e in out["effects"]}
    assert set(found) == set(want), out["verdict"]
    for effect, (param, value) in want.items():
        assert found[effect][param] == pytest.approx(value, rel=0.03), (effect, found[effect])
    assert out["explained"], out.get("unexplained")
