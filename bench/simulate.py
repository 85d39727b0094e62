"""Benchmark: 20 s of the nonlinear 2-mode flexible arm at 1 kHz, armlab vs python-control.

Issue 2, "Benchmark". The default rig (``flexarm-default``, 2 clamped-free
modes, nonlinear equations (1.7)–(1.8), noise off) is driven by the chirp
torque of ``plant.excitation`` (0.5 → 40 Hz over the run) and simulated
twice on the same time grid
t_k = k h, h = 1 ms, with the same zero-order hold (command U[k] on
[t_k, t_{k+1})):

* armlab: the one entry point ``plant.simulate.simulate_full`` (numba kernel
  ``plant.flexarm.kernel``, Lawson–RK4 with the linear part exact), timed end
  to end after one warm-up call so that numba compilation is excluded; the
  kernel alone (``run_open_loop``) is timed too;
* baseline: ``control.input_output_response`` of a ``control.nlsys`` whose
  update function is the reference right-hand side
  ``plant.flexarm.model.derivatives(x, u, m)``, one call per sample interval
  with the held sample U[k] as its constant input (see ``run_baseline`` for
  why), solved by ``solve_ivp`` with tight tolerances (DOP853, rtol 1e-10,
  atol 1e-12, max_step h) so that the baseline itself is accurate.

Amplitude. The arm is undamped, and the chirp crosses the first hub-free
mode (9.4 Hz) near t = 4.5 s. At ``excitation``'s default amplitude
(0.1 × peak torque = 0.508 N m) the resonance drives the modal model far
beyond its validity (tip deflection > L), where the second-order model is
sensitive to initial conditions: any two accurate integrators part by O(1) rad
after ~5 s, so no trajectory comparison means anything there. The benchmark
uses 0.05 N m: tip deflection ≤ 5 % of L (inside the model's range, the
inertia guard ``saturate_inertia`` never active), with the nonlinear terms
still moving θ by far more than the 1e-6 rad tolerance (``nonlinear_effect_rad``
compares with the linearised kernel).

Prints one JSON object: ``armlab_s``, ``baseline_s``, ``speedup``
(baseline_s / armlab_s), ``realtime_factor`` (simulated s / armlab wall s),
``max_abs_diff_rad`` (max |θ_armlab − θ_baseline| over the grid), plus the
kernel-only figures and the goals (≥ 400× real time, ≥ 20× faster, 1e-6 rad).

Run: ``.venv/bin/python bench/simulate.py [--duration S] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import control
import numpy as np

from plant.effects.base import ArmTruth
from plant.excitation import excitation
from plant.flexarm import kernel
from plant.flexarm.model import arm_model, derivatives
from plant.rig import load_rig
from plant.simulate import simulate_full

RIG = "flexarm-default"
AMPLITUDE = 0.05  # N m, see the module docstring
GOALS = {"realtime_factor": 400.0, "speedup": 20.0, "max_abs_diff_rad": 1e-6}


def run_armlab(rig, U: np.ndarray, duration: float, nonlinear: bool = True) -> np.ndarray:
    """θ(t_k) (n,) through the simulation entry point (true states, no sensor noise)."""
    sim = simulate_full(rig, U, duration, ArmTruth(nonlinear=nonlinear), noise=False, include_q=False)
    return sim.states[:, 0]


def time_kernel(rig, U: np.ndarray, repeat: int) -> float:
    """Best wall time (s) of the compiled loop alone, plant already built."""
    plant = kernel.build_arm_plant(rig)
    wk = plant.workspace()
    Y = np.zeros((len(U), plant.n_outputs))
    X = np.zeros((len(U), plant.n_aug))
    best = math.inf
    for _ in range(repeat):
        x = plant.initial_state()
        t0 = time.perf_counter()
        kernel.run_open_loop(x, U, plant.params, wk, Y, X)
        best = min(best, time.perf_counter() - t0)
    return best


def run_baseline(rig, U: np.ndarray, h: float) -> tuple[np.ndarray, int]:
    """θ(t_k) (n,) from python-control on the same equations and hold; also the RHS call count.

    The held command jumps at every t_k, and an adaptive solver stepping
    across such jumps is neither accurate nor fast (tried on 2 s: one call
    over the whole span, DOP853 at rtol 1e-10, U[floor(t/h)] in the update
    function, took ~500 RHS evaluations per sample and 60 s, and still missed
    the per-interval solution by 3e-6 rad). So the baseline does what a correct ZOH
    simulation with python-control does: one ``input_output_response`` per
    sample interval [t_k, t_{k+1}], on which the input — U[k] at both ends —
    is constant, starting from the previous interval's final state.
    """
    m = arm_model(rig)
    n = len(U)
    held = np.clip(U, -rig.motor.peak_torque, rig.motor.peak_torque)  # the kernel clips too
    calls = [0]

    def update(t, x, u, params):
        calls[0] += 1
        return derivatives(x, float(u[0]), m)

    sys_ = control.nlsys(update, None, inputs=1, states=m.n_states, name="flexarm")
    x = np.zeros(m.n_states)
    theta = np.empty(n)
    opts = {"rtol": 1e-10, "atol": 1e-12, "max_step": h}
    for k in range(n):
        theta[k] = x[0]
        resp = control.input_output_response(sys_, [k * h, (k + 1) * h], held[k], x,
                                             solve_ivp_method="DOP853", solve_ivp_kwargs=opts)
        x = np.asarray(resp.states)[:, -1]
    return theta, calls[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--repeat", type=int, default=5, help="armlab repetitions; the best is reported")
    ap.add_argument("--amplitude", type=float, default=AMPLITUDE, help="chirp amplitude, N m")
    args = ap.parse_args(argv)

    rig = load_rig(RIG)
    h = rig.sampling.period
    U = excitation(rig, "chirp", args.duration, amplitude=args.amplitude)
    n = len(U)

    run_armlab(rig, U[:100], 100 * h)  # warm-up: numba compile / cache load
    best = math.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        theta = run_armlab(rig, U, args.duration)
        best = min(best, time.perf_counter() - t0)
    kernel_s = time_kernel(rig, U, args.repeat)
    theta_linear = run_armlab(rig, U, args.duration, nonlinear=False)

    print(f"baseline: python-control {control.__version__}, {n} samples ...", file=sys.stderr)
    t0 = time.perf_counter()
    theta_ref, calls = run_baseline(rig, U, h)
    baseline_s = time.perf_counter() - t0

    out = {
        "rig": RIG,
        "modes": rig.model.modes,
        "duration_s": args.duration,
        "rate_hz": rig.sampling.rate,
        "samples": n,
        "input": "chirp 0.5-40 Hz, %.3g N m" % args.amplitude,
        "armlab_s": best,
        "baseline_s": baseline_s,
        "speedup": baseline_s / best,
        "realtime_factor": args.duration / best,
        "max_abs_diff_rad": float(np.max(np.abs(theta - theta_ref))),
        "max_abs_theta_rad": float(np.max(np.abs(theta_ref))),
        "nonlinear_effect_rad": float(np.max(np.abs(theta - theta_linear))),
        "kernel_s": kernel_s,
        "kernel_realtime_factor": args.duration / kernel_s,
        "kernel_speedup": baseline_s / kernel_s,
        "baseline_rhs_calls": calls,
        "baseline_method": "control.input_output_response per sample interval (ZOH), "
                           "solve_ivp DOP853, rtol 1e-10, atol 1e-12, max_step h",
        "goals": GOALS,
    }
    out["goals_met"] = {
        "realtime_factor": out["realtime_factor"] >= GOALS["realtime_factor"],
        "speedup": out["speedup"] >= GOALS["speedup"],
        "max_abs_diff_rad": out["max_abs_diff_rad"] <= GOALS["max_abs_diff_rad"],
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
