"""``armlab design``: a controller's gains and closed-loop poles for a rig, from the shell.

Only argparse at import time (``armlab --help`` stays fast); numpy, the
plant and python-control are imported when the command runs.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="design a controller and print its gains and closed-loop poles",
                       description="Design a controller for a rig (default weights, or --weights) and print "
                                   "its gains (K and the estimator's L for the LQR family) and the "
                                   "closed-loop poles of the linear model.")
    p.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    p.add_argument("--controller", required=True, help="pd, lqr, lqr-kalman, lqr-finite, computed-torque, pid")
    p.add_argument("--weights", help='JSON object of design weights, e.g. \'{"preset": "seed"}\'')
    p.add_argument("--gains", help="JSON object of gains set directly")
    p.add_argument("--force", action="store_true", help="accept gains whose closed loop is unstable")
    p.add_argument("--json", action="store_true", help="print the full gains object as JSON")
    p.set_defaults(func=run_design)


def _json_arg(name: str, text: str | None) -> dict | None:
    from plant.errors import InputError

    if text is None:
        return None
    try:
        v = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"--{name}: not valid JSON ({exc})") from None
    if not isinstance(v, dict):
        raise InputError(f"--{name}: must be a JSON object")
    return v


def run_design(args: argparse.Namespace) -> int:
    import numpy as np

    from controllers.registry import make_controller
    from plant.rig import load_rig

    rig = load_rig(args.rig)
    ctl = make_controller(args.controller, rig, weights=_json_arg("weights", args.weights))
    gains = _json_arg("gains", args.gains)
    if gains:
        ctl = ctl.with_gains(gains, force=args.force)
    g = ctl.gains()
    if args.json:
        print(json.dumps(g))
        return 0
    np.set_printoptions(precision=5, suppress=False, linewidth=110)
    print(f"{ctl.name} on {rig.name} (h = {g['sample_time']} s)")
    for key in ("K", "L", "kp", "ki", "kd"):
        if key in g:
            print(f"{key} =\n{np.array(g[key])}")
    for key in ("controller_poles", "estimator_poles", "poles"):
        if key in g:
            s = np.array(g[key])
            print(f"{key.replace('_', ' ')} (1/s): " + ", ".join(f"{re:.4g}{im:+.4g}j" for re, im in s))
    print(f"largest closed-loop |eigenvalue|: {g['max_eigenvalue_magnitude']:.6f}")
    return 0
