"""Benchmark: `armlab analyze` on a 20 s, 1 kHz record, and the effect toggle.

Prints one JSON object: ``analyze_s`` (wall time of the whole command, as a
user runs it: process start, numba cache load, reading the CSV, the analysis
with the full effect library, the JSON), ``analyze_inprocess_s`` (the
``analyze()`` call alone), ``toggle_ms`` (re-simulating the record with one
effect switched on, the dashboard's switch: median of 5), and what was found.
Goals (issue 3): analysis ≤ 10 s on 2 cores (aim 3 s), toggle ≤ 200 ms.

Issue 15 (physics outside the library) adds, on a 20 s, 1 kHz record with air
drag (a user effect, ≈ 0.006 N m s²/rad² |θ̇|θ̇) under the same controller:
``drag_analyze_s`` / ``drag_analyze_no_terms_s`` (the in-process analysis with
and without the term search), ``terms_s`` (the term search alone),
``user_effect_fit_s`` (screening and fitting the user effect ``aero_drag`` on the
nominal model, as the library's effects are), and ``switch_ms`` (re-simulating
the record with a suggested term switched on). Goals: whole analysis ≤ 5 s,
a user effect fitted ≤ 2 s, a switch ≤ 200 ms.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    from analysis.api import analyze, simulate_choice
    from plant.effects import Effect
    from plant.measurement import read_csv
    from plant.rig import load_rig
    from plant.simulate import simulate

    rig = load_rig("flexarm-default")

    def pd(k, t, y):
        ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
        return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "record.csv"
        simulate(rig, pd, 20.0, ["hub_coulomb_friction:torque=0.04", "modal_damping:ratio=0.01"], seed=3).write_csv(path)
        cmd = [sys.executable, "-m", "armlab", "analyze", "--rig", "flexarm-default", "--data", str(path), "--json"]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        subprocess.run(cmd, capture_output=True, env=env, check=True)  # warm the numba cache once
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, env=env, check=True, text=True)
        analyze_s = time.perf_counter() - t0
        out = json.loads(proc.stdout)
        rec = read_csv(path)
    t0 = time.perf_counter()
    res = analyze(rig, rec)
    inproc = time.perf_counter() - t0
    times = []
    for i in range(5):
        eff = [Effect("hub_viscous_friction", {"coefficient": 0.01 + 0.002 * i})]  # a new model each time
        t0 = time.perf_counter()
        simulate_choice(res, eff)
        times.append(1e3 * (time.perf_counter() - t0))
    # ---- physics outside the library (issue 15)
    from analysis import discover
    from analysis.api import analyze_context
    from analysis.usersig import user_signature
    from plant.effects import register_user
    from plant.effects.user import load_effect_file

    ues = load_effect_file(ROOT / "examples" / "aero_drag.toml")
    register_user(ues)
    drag = simulate(rig, pd, 20.0, ["user:aero_drag:c=0.006"], seed=3)
    t0 = time.perf_counter()
    res_d = analyze(rig, drag)
    drag_s = time.perf_counter() - t0
    out_d = res_d.to_json()
    t0 = time.perf_counter()
    analyze(rig, drag, terms=False)
    drag_nt_s = time.perf_counter() - t0
    ctx_res = analyze_context(rig, drag)
    eng = discover.Engine(ctx_res.family)
    try:
        sig = user_signature(ues[0])
        base = eng.evaluate([])
        ctx = discover.make_context(ctx_res.family, base, None)
        t0 = time.perf_counter()
        fit = discover.finalize(discover.refine(eng, [], discover.finalize(
            discover.screen(eng, [], sig, ctx, base.residual), ctx), ctx, base.residual), ctx)
        fit_s = time.perf_counter() - t0
    finally:
        eng.close()
    sw = []
    for i in range(5):
        e = [Effect("user:aero_drag", {"c": 0.004 + 0.0005 * i})]
        t0 = time.perf_counter()
        simulate_choice(ctx_res, e)
        sw.append(1e3 * (time.perf_counter() - t0))
    terms = out_d.get("unexplained", {}).get("terms", [])
    print(json.dumps({
        "analyze_s": round(analyze_s, 3),
        "drag_analyze_s": round(drag_s, 3),
        "drag_analyze_no_terms_s": round(drag_nt_s, 3),
        "terms_s": out_d.get("terms_s"),
        "user_effect_fit_s": round(fit_s, 3),
        "user_effect_fitted": fit.params,
        "switch_ms": round(statistics.median(sw), 1),
        "drag_verdict": out_d["verdict"], "drag_explained": out_d["explained"],
        "drag_first_term": terms[0]["expression"] if terms else None,
        "analyze_inprocess_s": round(inproc, 3),
        "toggle_ms": round(statistics.median(times), 1),
        "evaluations": out["evaluations"],
        "verdict": out["verdict"],
        "record_s": 20.0,
        "cpus": os.cpu_count(),
        "load_avg": os.getloadavg()[0],
        "goals": {"analyze_s": 5.0, "analyze_aim_s": 3.0, "toggle_ms": 200.0, "user_effect_fit_s": 2.0,
                  "switch_ms": 200.0},
    }))


if __name__ == "__main__":
    main()
