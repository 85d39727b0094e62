"""identify proposes only what the data demands (issue 14).

The records here come from an independent continuum model — the Hermite-cubic
FE arm of tests/analysis/fe_arm.py (its own matrices, exact ZOH integration,
its own damping and sensor models; the plant code is never run) — so the
arm rings at the continuum's frequencies, not at an assumed-modes model's.
A rig file that describes the simulated arm correctly must get no proposal,
whatever its pinned mode set, over randomised rigs, excitations, damping and
noise; a rig file with the tip mass 10 % off must get the tip-mass proposal.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.identify import identify
from plant.rig import load_rig, with_values

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
from fe_arm import FEArm  # noqa: E402

RIG = load_rig("flexarm-default")
DURATION = 20.0


def excitation(kind: str, rng: np.random.Generator, peak: float) -> np.ndarray:
    """Torque per sample (1 kHz): a rest-to-rest doublet then release, a PRBS, or slow triangles."""
    n = int(DURATION * 1000)
    u = np.zeros(n)
    if kind == "release":
        i, w = int(rng.uniform(0.05, 0.3) * 1000), int(rng.uniform(0.015, 0.03) * 1000)
        u[i:i + w], u[i + w:i + 2 * w] = peak, -peak
    elif kind == "prbs":
        hold = int(rng.integers(3, 8))
        u = np.repeat(rng.choice([-peak, peak], n // hold + 1), hold)[:n]
    else:  # ramp: a slow cosine of period 10 s (two periods), so the frictionless hub slides both ways
        t = np.arange(n) / 1000.0
        u = peak * np.cos(2 * np.pi * t / 10.0)
    return u


def random_rig(rng: np.random.Generator):
    """A plausible arm: hub 1e-3…3 kg m² (the spec's light hub to the thesis's heavy ones), tip 0…0.3 kg,
    length 0.6…1.0 m, thickness 2…4 mm."""
    return with_values(RIG, {
        "hub.inertia": float(np.exp(rng.uniform(np.log(1e-3), np.log(3.0)))),
        "tip.mass": float(rng.choice([0.0, rng.uniform(0.02, 0.3)])),
        "tip.inertia": float(rng.uniform(0.0, 1e-4)),
        "arm.length": float(rng.uniform(0.6, 1.0)),
        "arm.thickness": float(rng.uniform(0.002, 0.004)),
    })


def fe_record(rig, kind: str, rng: np.random.Generator, zeta: float, noise: float, colored: bool, seed: int):
    # torque scaled to the rigid inertia (the default rig's 0.18 kg m² takes the plain values), within the motor
    a, L = rig.arm, rig.arm.length
    scale = max(1.0, (rig.hub.inertia + a.rho_a * L**3 / 3 + rig.tip.mass * L**2 + rig.tip.inertia) / 0.18)
    peak = min(rig.motor.peak_torque, {"release": 0.5, "prbs": 0.25, "ramp": 0.25}[kind] * scale)
    u = excitation(kind, rng, peak)
    fe = FEArm(rig, n_el=24, damping_ratio=zeta)
    return fe.simulate(lambda k, t, y: u[k], DURATION, noise_scale=noise, colored=colored, seed=seed)


CASES = [(s, kind) for s in range(5) for kind in ("release", "prbs", "ramp")]


@pytest.mark.parametrize("seed, kind", CASES)
def test_a_correct_rig_file_gets_no_proposal(seed, kind):
    rng = np.random.default_rng(1000 + seed)
    rig = RIG if seed == 0 else random_rig(rng)
    zeta = float(rng.uniform(0.002, 0.02))
    noise = float(rng.uniform(0.5, 3.0))
    rec = fe_record(rig, kind, rng, zeta, noise, bool(rng.integers(2)), seed)
    for pinned in ("auto", "clamped-free"):  # the rig file's mode set must not matter
        r = with_values(rig, {"model.boundary": pinned})
        res = identify(r, rec)
        cor = res["corrections"]
        detail = [(c["quantity"], round(c["measured"], 5), round(c["model"], 5), c["z"]) for c in res["comparison"]]
        assert cor["consistent"] and cor["proposals"] == [], (kind, pinned, res["method"], detail, cor["note"])


@pytest.mark.parametrize("off", [1.1, 0.9])
def test_tip_mass_ten_percent_off_is_proposed(off):
    rng = np.random.default_rng(7)
    rec = fe_record(RIG, "release", rng, 0.005, 1.0, False, 7)
    wrong = with_values(RIG, {"tip.mass": RIG.tip.mass * off})
    res = identify(wrong, rec)
    cor = res["corrections"]
    assert not cor["consistent"]
    tips = [p for p in cor["proposals"] if list(p["updates"]) == ["tip.mass"]]
    assert tips, [p["text"] for p in cor["proposals"]]
    p = tips[0]
    assert abs(p["updates"]["tip.mass"] - RIG.tip.mass) < max(3 * p["sd"]["tip.mass"], 0.01 * RIG.tip.mass)
    assert p["sd"]["tip.mass"] < 0.05 * RIG.tip.mass  # an uncertainty, and a useful one
