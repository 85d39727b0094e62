"""Benchmark: each identification method on a 20 s, 1 kHz record, beside scipy.signal's welch/csd.

Issue 9, "Benchmark". Records of the default rig (``flexarm-default``, the
spec's sensor noise, modal damping 1 %), simulated once:

* ``fft_ms`` — ``identify(method="free")`` on a release after a 20 ms
  rest-to-rest move: segment, zero-padded exponential-window FFT of three
  strain channels, peel-off fits of every mode, half-power and decrement per
  gauge, hub state, mode shapes, the model comparison and the corrections;
* ``sweep_ms`` — ``identify(method="sweep")`` on a PRBS (2 ms hold,
  0.25 N m): Welch H₁ and coherence at two resolutions for θ̇ and three
  strains, the arm-structure fit, the nominal model's response, JSON;
  ``sweep_motor_ms`` the same on the seed's motor (``plant.motor``: amplifier
  pole, two motor poles, tach resonance) with the motor-structure fit;
* ``ramp_ms`` — ``identify(method="ramp")`` on a slow triangle ramp in both
  directions (Coulomb 0.05 N m, viscous 0.02 N m s/rad);
* ``baseline_ms`` — the spectral part done with scipy directly:
  ``scipy.signal.welch`` of the three strain channels of the free record plus
  ``scipy.signal.csd``/``welch`` of torque → [θ̇, ε₁..ε₃] of the sweep record
  (the same segment lengths), i.e. spectra only, no peaks, fits or JSON.
  ``spectra_ours_ms`` is our own Welch (``analysis.identify.frf.welch``) on the
  same sweep data, for the like-for-like comparison.

Each figure is the median of ``--repeat`` runs after one warm-up run (numba
and import costs excluded). Goal: each method under 500 ms.

Run: ``.venv/bin/python bench/identify.py [--repeat N]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.identify import identify  # noqa: E402
from analysis.identify.frf import welch  # noqa: E402
from plant.excitation import excitation  # noqa: E402
from plant.measurement import Record  # noqa: E402
from plant.motor import motor_params, simulate_motor  # noqa: E402
from plant.rig import load_rig  # noqa: E402
from plant.simulate import simulate  # noqa: E402

GOAL_MS = 500.0
N = 20000


def records(rig):
    u = np.zeros(N)
    u[100:120], u[120:140] = 0.5, -0.5
    free = simulate(rig, u, 20.0, ["modal_damping:ratio=0.01"], seed=1)
    prbs = excitation(rig, "prbs", 20.0, amplitude=0.25, seed=3, hold=0.002)
    sweep = simulate(rig, prbs, 20.0, ["modal_damping:ratio=0.01"], seed=2)
    t = np.arange(N) / 1000.0
    ph = np.mod(t, 5.0) / 5.0
    ramp_u = 0.25 * np.where(ph < 0.5, 2 * ph, 2 - 2 * ph) * np.where(np.mod(t, 10.0) < 5.0, 1.0, -1.0)
    ramp = simulate(rig, ramp_u, 20.0, ["hub_coulomb_friction:torque=0.05", "hub_viscous_friction:coefficient=0.02",
                                        "modal_damping:ratio=0.01"], seed=3)
    rng = np.random.default_rng(4)
    mp = motor_params(rig, amplifier_time_constant=1 / (2 * math.pi * 40), tach_resonance=2 * math.pi * 250,
                      tach_damping=0.05)
    um = 0.3 * np.repeat(rng.choice([-1.0, 1.0], N // 2 + 1), 2)[:N]
    mo = simulate_motor(mp, um, 1e-3, rng=rng, tach_noise=0.15, encoder_step=rig.sensors.encoder_step)
    motor = Record(t, {"torque": um, "theta": mo["theta"], "theta_dot": mo["theta_dot"]}, {})
    return free, sweep, ramp, motor


def timed(fn, repeat: int) -> float:
    fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(out))


def baseline(free, sweep) -> None:
    fs = 1000.0
    eps = free.matrix(["eps1", "eps2", "eps3"])
    signal.welch(eps, fs=fs, nperseg=N // 4, axis=0)
    u = sweep["torque"]
    Y = sweep.matrix(["theta_dot", "eps1", "eps2", "eps3"])
    for nper in (1024, 4096):
        signal.welch(u, fs=fs, nperseg=nper)
        signal.welch(Y, fs=fs, nperseg=nper, axis=0)
        signal.csd(u[:, None], Y, fs=fs, nperseg=nper, axis=0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".cache" / "numba"))
    rig = load_rig("flexarm-default")
    free, sweep, ramp, motor = records(rig)
    checks = {"free": identify(rig, free, method="free"), "sweep": identify(rig, sweep, method="sweep"),
              "ramp": identify(rig, ramp, method="ramp"), "motor": identify(rig, motor, method="sweep")}
    out = {
        "fft_ms": timed(lambda: identify(rig, free, method="free"), args.repeat),
        "sweep_ms": timed(lambda: identify(rig, sweep, method="sweep"), args.repeat),
        "sweep_motor_ms": timed(lambda: identify(rig, motor, method="sweep"), args.repeat),
        "ramp_ms": timed(lambda: identify(rig, ramp, method="ramp"), args.repeat),
        "baseline_ms": timed(lambda: baseline(free, sweep), args.repeat),
        "spectra_ours_ms": timed(lambda: [welch(sweep["torque"], sweep.matrix(["theta_dot", "eps1", "eps2", "eps3"]),
                                                1e-3, n) for n in (1024, 4096)], args.repeat),
        "record": {"duration_s": 20.0, "rate_hz": 1000.0, "samples": N},
        "goal_ms": GOAL_MS,
        "results": {
            "free_f_hz": [m["f_hz"] for m in checks["free"]["free"]["modes"]],
            "free_zeta": [m["zeta"] for m in checks["free"]["free"]["modes"]],
            "sweep_structure": checks["sweep"]["sweep"]["fit"]["structure"],
            "motor_real_poles_per_s": sorted(q["re"] for q in checks["motor"]["sweep"]["fit"]["poles"] if q["im"] == 0),
            "ramp_J_T": checks["ramp"]["ramp"]["parameters"]["J_T"]["value"],
            "ramp_coulomb": checks["ramp"]["ramp"]["parameters"]["coulomb"]["value"],
        },
        "repeat": args.repeat,
        "load_average": list(os.getloadavg()),
    }
    out["within_goal"] = all(out[k] < GOAL_MS for k in ("fft_ms", "sweep_ms", "sweep_motor_ms", "ramp_ms"))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
