"""Benchmark: the nominal model's physical fidelity against the exact continuum (issue 14).

For three rigs — the default (the spec's light hub, η = 0.0085), a heavy-hub
arm like the thesis's (η ≈ 7) and a short stiff arm with a heavy tip — this
measures, for the nominal structure each rig gets (``plant.flexarm.structure``):

* ``freq_err``: per hub-free mode of the model, |f_model / f_exact − 1| in %,
  f_exact the root of the frequency equation with hub inertia, tip mass and
  tip inertia (``plant.flexarm.exact``; itself checked against an FE beam in
  tests/plant/test_exact.py);
* ``strain_ratio_err``: per hub-free mode, the largest difference between the
  model's and the exact mode's strain ratios at the gauges (ε_k / ε_ref, the
  reference the largest gauge), in % of the reference — what the
  characterise page's mode-shape check compares;
* ``false_proposals``: of ``records`` records of each rig simulated by an
  independent FE beam (tests/analysis/fe_arm.py, 24 Hermite elements, its own
  damping and noise; a release, a PRBS or a slow ramp with random damping
  0.2–2 % and noise 0.5–3× the spec's), how many make ``identify`` propose a
  rig-file correction although the rig file is right.

The same figures for 2 clamped-free modes (the old default) are printed under
``clamped_free_2`` for comparison. Goals: freq_err_max ≤ 0.1 %,
strain_ratio_err_max ≤ 2 %, false_proposals = 0.

Prints one JSON object. Run:
``.venv/bin/python bench/fidelity.py [--records N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "tests" / "analysis"))

from analysis.identify import IdentifyError, identify  # noqa: E402
from analysis.identify.shapes import model_modes  # noqa: E402
from fe_arm import FEArm  # noqa: E402
from plant.flexarm.exact import exact_curvature, exact_frequencies_hz  # noqa: E402
from plant.flexarm.model import arm_model, system_frequencies_hz  # noqa: E402
from plant.rig import load_rig, with_values  # noqa: E402

GOALS = {"freq_err_max": 0.1, "strain_ratio_err_max": 2.0, "false_proposals": 0}


def rigs() -> dict:
    base = load_rig("flexarm-default")
    return {
        "flexarm-default": base,
        "heavy-hub": with_values(base, {"rig.name": "heavy-hub", "hub.inertia": 2.0, "tip.mass": 0.05,
                                        "tip.inertia": 1e-5}),
        "short-stiff-heavy-tip": with_values(base, {"rig.name": "short-stiff-heavy-tip", "arm.length": 0.6,
                                                    "arm.thickness": 0.004, "tip.mass": 0.3, "tip.inertia": 2e-4,
                                                    "hub.inertia": 0.01}),
    }


def model_errors(rig, boundary: str | None = None, modes: int | None = None) -> dict:
    """Per-mode frequency and strain-ratio errors (%) of a model of ``rig`` against the exact continuum."""
    m = arm_model(rig, modes=modes, boundary=boundary)
    n = m.n_modes
    f = system_frequencies_hz(m)
    fx = exact_frequencies_hz(rig, n, "free")
    _, V = model_modes(m, "free")
    S = m.C_eps @ V[1:]                      # model strain at the gauges per hub-free mode
    X = exact_curvature(rig, n, rig.gauges.positions)
    ratio_err = []
    for k in range(n):
        ref = int(np.argmax(np.abs(X[k])))
        model = S[:, k] / S[ref, k]
        ratio_err.append(float(100 * np.max(np.abs(model - X[k] / X[k, ref]))))
    return {"boundary": m.modes.boundary, "modes": n, "f_model_hz": f.tolist(), "f_exact_hz": fx.tolist(),
            "freq_err": (100 * np.abs(f / fx - 1)).tolist(), "strain_ratio_err": ratio_err}


def fe_records(rig, n: int, rng: np.random.Generator):
    kinds = ("release", "prbs", "ramp")
    # torque scaled to the arm's rigid inertia (the default's 0.18 kg m² takes the plain values)
    a, L = rig.arm, rig.arm.length
    scale = (rig.hub.inertia + a.rho_a * L**3 / 3 + rig.tip.mass * L**2 + rig.tip.inertia) / 0.18
    for i in range(n):
        kind = kinds[i % 3]
        N = 20000
        if kind == "release":
            u = np.zeros(N)
            a, w = int(rng.uniform(0.05, 0.3) * 1000), int(rng.uniform(0.015, 0.03) * 1000)
            pk = min(rig.motor.peak_torque, 0.5 * max(1.0, scale))
            u[a:a + w], u[a + w:a + 2 * w] = pk, -pk
        elif kind == "prbs":
            hold = int(rng.integers(3, 8))
            pk = min(rig.motor.peak_torque, 0.25 * max(1.0, scale))
            u = np.repeat(rng.choice([-pk, pk], N // hold + 1), hold)[:N]
        else:
            u = min(rig.motor.peak_torque, 0.25 * max(1.0, scale)) * np.cos(2 * np.pi * np.arange(N) / 1000.0 / 10.0)
        zeta, noise = float(rng.uniform(0.002, 0.02)), float(rng.uniform(0.5, 3.0))
        fe = FEArm(rig, n_el=24, damping_ratio=zeta)
        rec = fe.simulate(lambda k, t, y: u[k], 20.0, noise_scale=noise, colored=bool(rng.integers(2)),
                          seed=int(rng.integers(1 << 30)))
        yield kind, zeta, noise, rec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=6, help="FE records per rig for the false-proposal count")
    ap.add_argument("--seed", type=int, default=14)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    per_rig, old, false, total, failed, refused = {}, {}, 0, 0, [], []
    for name, rig in rigs().items():
        e = model_errors(rig)
        old[name] = model_errors(rig, boundary="clamped-free", modes=2)
        props = []
        for kind, zeta, noise, rec in fe_records(rig, args.records, rng):
            total += 1
            try:
                res = identify(rig, rec)
            except IdentifyError as exc:  # the record is refused: no proposal either, but say so
                refused.append({"rig": name, "kind": kind, "zeta": zeta, "noise": noise, "error": str(exc)})
                continue
            if res["corrections"]["proposals"]:
                false += 1
                failed.append({"rig": name, "kind": kind, "zeta": zeta, "noise": noise,
                               "proposal": res["corrections"]["proposals"][0]["text"]})
            props.append({"kind": kind, "method": res["method"], "chi2": res["corrections"]["chi2_nominal"],
                          "dof": res["corrections"]["dof"], "proposals": len(res["corrections"]["proposals"])})
        e["identify"] = props
        per_rig[name] = e
    out = {
        "freq_err_max": max(max(e["freq_err"]) for e in per_rig.values()),
        "strain_ratio_err_max": max(max(e["strain_ratio_err"]) for e in per_rig.values()),
        "false_proposals": false,
        "records": total,
        "units": "freq_err and strain_ratio_err in %",
        "goals": GOALS,
        "rigs": per_rig,
        "clamped_free_2": {"freq_err_max": max(max(e["freq_err"]) for e in old.values()),
                           "strain_ratio_err_max": max(max(e["strain_ratio_err"]) for e in old.values()),
                           "rigs": old},
        "false_proposal_detail": failed,
        "refused": refused,
        "seconds": time.perf_counter() - t0,
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
