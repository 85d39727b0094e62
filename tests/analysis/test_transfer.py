"""analysis.transfer: what an AnalysisResult holds crosses a process boundary (the server's analysis worker)."""

from __future__ import annotations

import pickle

import numpy as np


def test_rigs_and_signatures_round_trip():
    from analysis import transfer
    from analysis.signatures import SIGNATURES
    from analysis.usersig import user_signature
    from plant.effects.user import load_effects
    from plant.rig import load_rig

    rig = load_rig("flexarm-default")
    assert transfer.loads(transfer.dumps(rig)) == rig            # its frozen tables, frozen again
    lib = SIGNATURES["hub_coulomb_friction"]
    assert transfer.loads(transfer.dumps(lib)) is lib            # a library signature by its id
    ue = load_effects('[effect.drag]\nenters = "hub_torque"\nexpression = "-c * theta_dot"\n'
                      'params = { c = 0.001 }\nbounds = { c = [0.0, 1.0] }\n')[0]
    sig = user_signature(ue)
    back = transfer.loads(transfer.dumps(sig))                   # a generic one rebuilt from its recipe
    assert back.id == sig.id == "user:drag" and back.vector == sig.vector
    lo, hi = back.bounds(None)
    assert np.allclose(lo, [0.0]) and np.allclose(hi, [1.0])
    assert back.to_params(np.array([0.25]), None) == {"c": 0.25}
    assert pickle.loads(transfer.dumps({"sig": sig}))["sig"].id == "user:drag"   # plain pickle reads the bytes
