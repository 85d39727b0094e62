"""Benchmark: time per control step, armlab controllers vs python-control per step.

Issue 4, "Benchmark". Each controller is fed the same recorded
measurements (a closed-loop run on the simulated rig with sensor noise, so
the numbers move like real data) and stepped N times; the figure is the
median over ``--repeat`` runs of the mean time per step.

* ``step_us``: ``lqr-kalman`` on ``flexarm-default`` — filter-form Kalman
  correction, u = K(x_ref − x̂), clip, prediction (``controllers.lqg``).
* ``baseline_step_us``: the same LQR + Kalman law as a naive python-control
  user writes it — a discrete ``control.NonlinearIOSystem`` whose state is
  x̂(k|k−1), with ``updfcn``/``outfcn`` in numpy, called per step through
  ``sys.output(t, x, y)`` then ``sys.dynamics(t, x, y)`` (the public
  per-step API of python-control 0.10). Its command is checked equal to
  armlab's (``max_abs_diff_nm``), so both compute the same thing.
* ``computed_torque_*``: ``computed-torque`` on ``chula2-default`` against a
  ``NonlinearIOSystem`` whose output function evaluates the same law with
  ``plant.scara.dynamics`` (``mass_matrix``, ``bias``, ``gravity``).
* also: per-step times of every other controller, and the linear
  ``control.ss`` variant of the LQG baseline.

Goals: ≤ 20 µs per step, ≥ 10× the naive baseline. Prints one JSON object.

Run: ``.venv/bin/python bench/controller_step.py [--steps N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from controllers import make_controller
from plant.rig import load_rig
from plant.simulate import simulate

GOALS = {"step_us": 20.0, "speedup": 10.0}


def _time_per_step(fn, Y: np.ndarray, SP: np.ndarray, repeat: int) -> float:
    """Median over ``repeat`` runs of the mean seconds per call fn(y, sp)."""
    n = Y.shape[0]
    for k in range(min(n, 200)):  # warm caches
        fn(Y[k], SP[k])
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(n):
            fn(Y[k], SP[k])
        runs.append((time.perf_counter() - t0) / n)
    return statistics.median(runs)


def _arm_data(rig, steps: int) -> tuple[np.ndarray, np.ndarray]:
    ctl = make_controller("lqr-kalman", rig)
    sp = np.zeros(1)

    def cb(k, t, y):
        sp[0] = 0.5 if t > 0.05 else 0.0
        return ctl.step(y, sp)

    rec = simulate(rig, cb, steps * rig.sampling.period, seed=3, include_q=False)
    Y = np.stack([rec["theta"], rec["theta_dot"], rec["eps1"], rec["eps2"], rec["eps3"]], axis=1)
    SP = np.where(rec.t > 0.05, 0.5, 0.0)[:, None]
    return np.ascontiguousarray(Y), np.ascontiguousarray(SP)


def _scara_data(rig, steps: int) -> tuple[np.ndarray, np.ndarray]:
    from controllers.trajectories import plan_joint_move

    move = plan_joint_move(rig, [0.0, 0.8, 0.25], [0.6, 0.2, 0.3], t0=0.02, duration=None)
    ctl = make_controller("computed-torque", rig)
    x0 = np.array([0.0, 0.8, 0.25, 0.0, 0.0, 0.0])
    ctl.reset(x0)

    def cb(k, t, y):
        return ctl.step(y, move.sample(t))

    rec = simulate(rig, cb, steps * rig.sampling.period, seed=3, x0=x0)
    Y = np.stack([rec[c] for c in ("theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")], axis=1)
    SP = np.array([move.sample(t) for t in rec.t])
    return np.ascontiguousarray(Y), np.ascontiguousarray(SP)


def naive_lqg(ctl):
    """The lqr-kalman law as a python-control NonlinearIOSystem (state x̂(k|k−1))."""
    import control

    d, dm = ctl.design, ctl.model
    A, B, C, Y, M, K = dm.A, dm.B, dm.C, dm.Y, d.M, d.K
    umax = dm.u_max

    def command(x, u):  # u = [y (5), θ_ref]
        xf = x + M @ (Y @ u[:-1] - C @ x)
        ref = np.zeros(A.shape[0])
        ref[0] = u[-1]
        return np.clip(K @ (ref - xf), -umax, umax), xf

    def updfcn(t, x, u, params):
        tau, xf = command(x, u)
        return A @ xf + B @ tau

    def outfcn(t, x, u, params):
        return command(x, u)[0]

    sys = control.NonlinearIOSystem(updfcn, outfcn, inputs=Y.shape[1] + 1, outputs=1, states=A.shape[0],
                                    dt=dm.h, name="lqg")
    state = {"x": np.zeros(A.shape[0])}

    def step(y, sp):
        u = np.concatenate([y, sp])
        out = sys.output(0.0, state["x"], u)
        state["x"] = sys.dynamics(0.0, state["x"], u)
        return float(out[0])

    return step


def naive_lqg_ss(ctl):
    """The unclipped LQG law as one discrete control.ss, stepped with dynamics/output."""
    import control

    d, dm = ctl.design, ctl.model
    A, B, C, Y, M, K = dm.A, dm.B, dm.C, dm.Y, d.M, d.K
    n = A.shape[0]
    F = np.eye(n) - M @ C
    e0 = np.zeros((n, 1))
    e0[0, 0] = 1.0
    # x̂⁺ = (A − BK)(F x̂ + MY y) + BK e₀ r,  u = −K(F x̂ + MY y) + K e₀ r
    Ad = (A - B @ K) @ F
    Bd = np.hstack([(A - B @ K) @ M @ Y, B @ K @ e0])
    Cd = -K @ F
    Dd = np.hstack([-K @ M @ Y, K @ e0])
    sys = control.ss(Ad, Bd, Cd, Dd, dm.h)
    state = {"x": np.zeros(n)}

    def step(y, sp):
        u = np.concatenate([y, sp])
        out = sys.output(0.0, state["x"], u)
        state["x"] = sys.dynamics(0.0, state["x"], u)
        return float(np.clip(out[0], -dm.u_max, dm.u_max))

    return step


def naive_computed_torque(ctl):
    """The computed-torque law as a python-control NonlinearIOSystem using plant.scara.dynamics."""
    import control

    from plant.scara.dynamics import bias, gravity, mass_matrix, scara_params

    p = scara_params(ctl.rig)
    kp, kd = np.array(ctl.kp), np.array(ctl.kd)
    lim = np.array([ctl.rig.limits.tau1, ctl.rig.limits.tau2, ctl.rig.limits.f3])
    h = ctl.rig.sampling.period

    def outfcn(t, x, u, params):  # x = [r(k−1), r(k−2)], u = [y (6), r (3)]
        q, qd, r = u[:3], u[3:6], u[6:9]
        rd = (r - x[:3]) / h
        rdd = (r - 2 * x[:3] + x[3:]) / h**2
        v = rdd + kd * (rd - qd) + kp * (r - q)
        return np.clip(mass_matrix(q, p) @ v + bias(q, qd, p) + gravity(q, p), -lim, lim)

    def updfcn(t, x, u, params):
        return np.concatenate([u[6:9], x[:3]])

    sys = control.NonlinearIOSystem(updfcn, outfcn, inputs=9, outputs=3, states=6, dt=h, name="ct")
    state = {"x": None}

    def step(y, sp):
        u = np.concatenate([y, sp])
        if state["x"] is None:
            state["x"] = np.concatenate([sp, sp])
        out = sys.output(0.0, state["x"], u)
        state["x"] = sys.dynamics(0.0, state["x"], u)
        return out

    return step


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per timed run")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs (median)")
    args = ap.parse_args(argv)
    arm, scara = load_rig("flexarm-default"), load_rig("chula2-default")
    Ya, SPa = _arm_data(arm, args.steps)
    Ys, SPs = _scara_data(scara, args.steps)
    out: dict[str, float | bool | dict] = {}

    lqg = make_controller("lqr-kalman", arm)
    out["step_us"] = 1e6 * _time_per_step(lqg.step, Ya, SPa, args.repeat)
    naive = naive_lqg(make_controller("lqr-kalman", arm))
    out["baseline_step_us"] = 1e6 * _time_per_step(naive, Ya, SPa, max(1, args.repeat // 2))
    out["speedup"] = out["baseline_step_us"] / out["step_us"]
    a, b = make_controller("lqr-kalman", arm), naive_lqg(make_controller("lqr-kalman", arm))
    out["max_abs_diff_nm"] = float(max(abs(a.step(Ya[k], SPa[k]) - b(Ya[k], SPa[k])) for k in range(Ya.shape[0])))
    out["baseline_statespace_step_us"] = 1e6 * _time_per_step(naive_lqg_ss(make_controller("lqr-kalman", arm)),
                                                              Ya, SPa, max(1, args.repeat // 2))

    ct = make_controller("computed-torque", scara)
    out["computed_torque_step_us"] = 1e6 * _time_per_step(ct.step, Ys, SPs, args.repeat)
    out["computed_torque_baseline_step_us"] = 1e6 * _time_per_step(
        naive_computed_torque(make_controller("computed-torque", scara)), Ys, SPs, max(1, args.repeat // 2))
    out["computed_torque_speedup"] = out["computed_torque_baseline_step_us"] / out["computed_torque_step_us"]
    a, b = make_controller("computed-torque", scara), naive_computed_torque(make_controller("computed-torque", scara))
    out["computed_torque_max_abs_diff"] = float(max(np.max(np.abs(a.step(Ys[k], SPs[k]) - b(Ys[k], SPs[k])))
                                                    for k in range(Ys.shape[0])))

    for name, rig, Y, SP in (("pd", arm, Ya, SPa), ("lqr", arm, Ya, SPa), ("lqr-finite", arm, Ya, SPa),
                             ("pid", scara, Ys, SPs)):
        out[f"{name.replace('-', '_')}_step_us"] = 1e6 * _time_per_step(make_controller(name, rig).step, Y, SP,
                                                                         args.repeat)
    out["goals"] = GOALS
    out["goals_met"] = bool(out["step_us"] <= GOALS["step_us"] and out["speedup"] >= GOALS["speedup"]
                            and out["computed_torque_step_us"] <= GOALS["step_us"]
                            and out["computed_torque_speedup"] >= GOALS["speedup"])
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
