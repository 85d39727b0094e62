"""``armlab modes`` and ``armlab simulate``: the physics core from the shell.

``simulate`` sits here rather than in ``plant`` because closed-loop inputs
(``--controller``) need ``controllers``, which ``plant`` must not import.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("modes", help="natural frequencies and βL of a rig's mode set",
                       description="Frequencies (Hz) and βL of the rig's mode set (hub locked for "
                                   "clamped-free), and the flexible-mode frequencies of the linearised "
                                   "model with the hub free.")
    p.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    p.add_argument("--modes", type=int, help="number of modes (default: the rig's model.modes)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_modes)

    s = sub.add_parser("simulate", help="write a measurement file from the plant model",
                       description="Simulate a rig (with optional hidden effects) and write a "
                                   "measurement CSV in the spec's format.")
    s.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    s.add_argument("--input", required=True,
                   help="open loop: step | pulses | chirp | prbs | zero | FILE.csv (columns t and the rig's inputs); "
                        "closed loop: closed-steps (setpoint steps) | closed-bang (bang-bang setpoint) under --controller")
    s.add_argument("--duration", type=float, required=True, help="seconds")
    s.add_argument("--out", required=True, help="output CSV path ('-' for stdout)")
    s.add_argument("--effect", action="append", default=[], metavar="ID:param=value",
                   help="hidden effect, repeatable (lists as a;b;c), e.g. hub_coulomb_friction:torque=0.05")
    s.add_argument("--effects", action="append", default=[], metavar="FILE.toml",
                   help="user effect file (spec §3.2), repeatable; then --effect user:NAME:param=value")
    s.add_argument("--amplitude", type=float, help="excitation amplitude (N m; default per input)")
    s.add_argument("--controller", help="closed-loop inputs: pd, lqr, lqr-kalman … (arm, default lqr); "
                                        "computed-torque, pid (SCARA, default computed-torque)")
    s.add_argument("--seed", type=int, default=0, help="noise and PRBS seed")
    s.add_argument("--no-noise", action="store_true", help="ideal sensors")
    s.set_defaults(func=run_simulate)


def modes_report(rig, n: int | None = None) -> dict:
    """The model's frequencies beside the exact continuum's, hub free and hub locked (JSON-safe).

    ``frequencies_hz`` and ``beta_l`` are the mode set's own (hub locked for
    clamped-free, hub free for pinned-free); ``system_frequencies_hz`` the
    linearised model's with the hub free. ``hub_free`` and ``hub_locked`` put
    each model value next to the exact root of the frequency equation
    (``plant.flexarm.exact``) with the model's error in per cent.
    """
    from plant.flexarm.exact import exact_frequencies_hz
    from plant.flexarm.model import arm_model, locked_frequencies_hz, system_frequencies_hz
    from plant.flexarm.strain import strain_inverse
    from plant.flexarm.structure import nominal_structure

    st = nominal_structure(rig)
    n = st.modes if n is None else n
    m = arm_model(rig, modes=n)
    inv = strain_inverse(m.C_eps) if m.C_eps.shape[0] >= n else None

    def side(model, hub):
        exact = exact_frequencies_hz(rig, n, hub)
        return {"model_hz": [float(f) for f in model], "exact_hz": [float(f) for f in exact],
                "error_percent": [float(100.0 * (a / b - 1.0)) for a, b in zip(model, exact)]}

    sysf = system_frequencies_hz(m)
    return {
        "rig": rig.name,
        "boundary": rig.model.boundary,
        "modes": n,
        "structure": {"modes": st.modes, "boundary": st.boundary, "pinned": list(st.pinned), "reason": st.reason},
        "frequencies_hz": [float(f) for f in m.clamped_frequencies_hz()],
        "beta_l": [float(b) for b in m.modes.beta],
        "system_frequencies_hz": [float(f) for f in sysf],
        "hub_free": side(sysf, "free"),
        "hub_locked": side(locked_frequencies_hz(m), "locked"),
        "strain_condition_number": None if inv is None else inv.cond,
    }


def run_modes(args: argparse.Namespace) -> int:
    from plant.errors import InputError
    from plant.rig import load_rig

    rig = load_rig(args.rig)
    if rig.kind != "flexible_arm":
        raise InputError(f"rig {rig.name!r} is a {rig.kind}; 'armlab modes' needs a flexible_arm rig")
    n = rig.model.modes if args.modes is None else args.modes
    if not 1 <= n <= 10:
        raise InputError(f"--modes = {n}: must be between 1 and 10")
    out = modes_report(rig, n)
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
        return 0
    locked = "hub locked" if rig.model.boundary == "clamped-free" else "hub inertia in the BCs"
    print(f"{rig.name}: {n} {rig.model.boundary} modes ({locked})")
    print(f"structure: {out['structure']['reason']}")
    print(f"{'mode':>4}  {'βL':>10}  {'hub-free model':>14}  {'exact':>10}  {'error':>9}  "
          f"{'hub-locked model':>16}  {'exact':>10}  {'error':>9}")
    fr, lk = out["hub_free"], out["hub_locked"]
    for i in range(n):
        print(f"{i + 1:>4}  {out['beta_l'][i]:>10.6f}  {fr['model_hz'][i]:>11.4f} Hz  {fr['exact_hz'][i]:>7.4f} Hz"
              f"  {fr['error_percent'][i]:>+8.4f}%  {lk['model_hz'][i]:>13.4f} Hz  {lk['exact_hz'][i]:>7.4f} Hz"
              f"  {lk['error_percent'][i]:>+8.4f}%")
    print("exact: the continuum's frequency equation with hub inertia, tip mass and tip inertia "
          "(physics-notes (2.3), (2.4)); hub free is how the torque-driven arm rings")
    if out["strain_condition_number"] is not None:
        print(f"strain → q condition number: {out['strain_condition_number']:.3g}")
    return 0


CLOSED = ("closed-steps", "closed-bang")


def closed_loop(rig, name: str, controller: str | None, amplitude: float | None, seed: int):
    """A controller callback for ``plant.simulate``: setpoint steps (or a bang-bang setpoint) under a controller.

    Arm: steps of ±``amplitude`` rad (default 0.5) every 2 s in a seeded random order (closed-steps),
    or ±amplitude alternating every 2 s (closed-bang). SCARA: joint-space steps of the same pattern
    around the middle of the workspace.
    """
    import numpy as np

    from controllers import make_controller
    from plant.rig import FlexArmRig

    arm = isinstance(rig, FlexArmRig)
    ctl = make_controller(controller or ("lqr" if arm else "computed-torque"), rig)
    a = 0.5 if amplitude is None else amplitude
    levels = np.random.default_rng(seed).uniform(-1.0, 1.0, 64)
    first = [True]

    def level(t: float) -> float:
        k = int(t / 2.0)
        if name == "closed-bang":
            return a if k % 2 == 0 else -a
        return 0.0 if k == 0 else a * levels[k % len(levels)]

    def step(k: int, t: float, y):
        if first[0]:
            ctl.reset(y)
            first[0] = False
        if arm:
            return ctl.step(y, np.array([level(t)]))
        r = np.array([0.3 + 0.6 * level(t), 0.5 - 0.5 * level(t), 0.25 + 0.1 * level(t)])
        return np.array(ctl.step(y, r), dtype=float)

    return step


def run_simulate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from plant.errors import InputError
    from plant.excitation import NAMES, excitation, input_from_csv
    from plant.rig import load_rig
    from plant.simulate import simulate, truth_for

    from plant.effects import register_user
    from plant.effects.user import load_effect_file

    rig = load_rig(args.rig)
    register_user([ue for f in args.effects for ue in load_effect_file(f, rig.kind)])
    truth = truth_for(rig, args.effect)
    if args.input in CLOSED:
        U = closed_loop(rig, args.input, args.controller, args.amplitude, args.seed)
    elif args.input in NAMES:
        U = excitation(rig, args.input, args.duration, amplitude=args.amplitude, seed=args.seed)
    else:
        U = input_from_csv(rig, Path(args.input), args.duration)
    meta = {"input": args.input, "effects": " ".join(args.effect) or "none"}
    print(f"simulating {rig.name} for {args.duration:g} s, input {args.input}, "
          f"effects: {meta['effects']}", file=sys.stderr)
    rec = simulate(rig, U, args.duration, truth, noise=not args.no_noise, seed=args.seed, meta=meta)
    if args.out == "-":
        rec.write_csv(sys.stdout)
    else:
        try:
            rec.write_csv(args.out)
        except OSError as exc:
            raise InputError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
        print(f"wrote {rec.n} samples to {args.out}", file=sys.stderr)
    return 0
