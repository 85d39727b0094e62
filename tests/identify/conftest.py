"""Simulated experiments shared by the identification tests (each simulated once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from idhelp import RIG, braked, doublet, ramp_torque
from plant.simulate import simulate


@pytest.fixture(scope="session")
def free_records():
    """Released after a short move, hub free, spec sensor noise: {(ratio, seed): record}."""
    return {(r, s): simulate(RIG, doublet(), 20.0, [f"modal_damping:ratio={r}"], seed=s)
            for r in (0.005, 0.01) for s in (1, 2)}


@pytest.fixture(scope="session")
def locked_record():
    """A pluck with the hub braked: q₁ = 10 mm, q₂ = 1 mm at rest, modal damping 1 %."""
    x0 = np.zeros(7)
    x0[1], x0[2] = 0.01, 0.001
    return simulate(braked(RIG), None, 20.0, ["modal_damping:ratio=0.01"], seed=3, x0=x0)


@pytest.fixture(scope="session")
def ramp_record():
    return simulate(RIG, ramp_torque(), 20.0, ["hub_coulomb_friction:torque=0.05",
                                               "hub_viscous_friction:coefficient=0.02",
                                               "modal_damping:ratio=0.01"], seed=4)
