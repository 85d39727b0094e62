"""The verdict's contract corpus (issue 16): record generators shared by the analysis tests and the browser.

Records from the project's simulator (``plant.simulate``): nothing hidden (closed and open loop, the
SCARA), a library effect, a slow effect on a long, heavy-tipped arm that the 0.2 s prediction hides,
and a finer independent beam (``fe_arm``). ``CASES[name]()`` gives ``(rig, record)``; ``SLOW`` names
the cases that take longest to analyse. Imported by ``tests/analysis/test_verdict.py``,
``test_discovery.py`` (``scara_track``) and ``tests/e2e/test_one_verdict.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from plant.excitation import excitation
from plant.rig import load_rig, with_values
from plant.scara.dynamics import scara_params
from plant.simulate import simulate

sys.path.insert(0, str(Path(__file__).parent))
from fe_arm import FEArm  # noqa: E402

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")
HEAVY = with_values(ARM, {"arm.length": 2.0, "tip.mass": 2.0})
PEAK = ARM.motor.peak_torque


def bang(k, t, y):
    """Bang-bang setpoint (±0.8 rad at 0.25 Hz), stiff PD: excites the higher modes."""
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -PEAK, PEAK))


def smooth(k, t, y):
    """Two sines tracked by a PD: a slow, quasi-static deflection."""
    ref = 0.6 * np.sin(2 * np.pi * 0.2 * t) + 0.3 * np.sin(2 * np.pi * 0.53 * t)
    return float(np.clip(6.0 * (ref - y[0]) - 0.8 * y[1], -PEAK, PEAK))


def scara_track(k, t, y):
    """The SCARA tracking three sines with a PD per joint and the quill's weight fed forward."""
    ref = np.array([0.6 * np.sin(2 * np.pi * 0.2 * t), 0.5 * np.sin(2 * np.pi * 0.31 * t + 1),
                    0.25 + 0.1 * np.sin(2 * np.pi * 0.25 * t)])
    u = np.array([400.0, 150.0, 2000.0]) * (ref - y[:3]) - np.array([60.0, 20.0, 200.0]) * y[3:]
    u[2] += scara_params(SCARA).m3 * SCARA.gravity
    return np.clip(u, [-300, -100, -500], [300, 100, 500])


CASES = {
    "clean-closed-loop": lambda: (ARM, simulate(ARM, bang, 8.0, seed=51)),
    "clean-open-prbs": lambda: (ARM, simulate(ARM, excitation(ARM, "prbs", 8.0, seed=52), 8.0, seed=52)),
    "coulomb": lambda: (ARM, simulate(ARM, bang, 6.0, ["hub_coulomb_friction:torque=0.05"], seed=7)),
    "slow-viscous-heavy-arm": lambda: (HEAVY, simulate(HEAVY, excitation(HEAVY, "step", 8.0, seed=3), 8.0,
                                                       ["hub_viscous_friction:coefficient=0.02"], seed=3)),
    "scara-clean": lambda: (SCARA, simulate(SCARA, scara_track, 8.0, seed=53)),
    # the quill's free run drifts from a payload fitted 4 k-step σ off: the free run may move it by 1 %
    "scara-payload": lambda: (SCARA, simulate(SCARA, scara_track, 8.0, ["payload:mass=1.5"], seed=25)),
    # a finer, independent beam: its truncated modes leave structured strain the library does not name
    "finer-beam": lambda: (ARM, FEArm(ARM).simulate(smooth, 8.0, seed=54)),
}
SLOW = ("scara-clean", "scara-payload", "finer-beam")
