"""Benchmark: `armlab analyze` on a 20 s, 1 kHz record, and the effect toggle.

Prints one JSON object: ``analyze_s`` (wall time of the whole command, as a
user runs it: process start, numba cache load, reading the CSV, the analysis
with the full effect library, the JSON), ``analyze_inprocess_s`` (the
``analyze()`` call alone), ``toggle_ms`` (re-simulating the record with one
effect switched on, the dashboard's switch: median of 5), and what was found.
Goals (issue 3): analysis ≤ 10 s on 2 cores (aim 3 s), toggle ≤ 200 ms.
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
    print(json.dumps({
        "analyze_s": round(analyze_s, 3),
        "analyze_inprocess_s": round(inproc, 3),
        "toggle_ms": round(statistics.median(times), 1),
        "evaluations": out["evaluations"],
        "verdict": out["verdict"],
        "record_s": 20.0,
        "cpus": os.cpu_count(),
        "load_avg": os.getloadavg()[0],
        "goals": {"analyze_s": 10.0, "analyze_aim_s": 3.0, "toggle_ms": 200.0},
    }))


if __name__ == "__main__":
    main()
