"""Randomised test: records with physics outside the library (issue 15).

Makes records with user effects — air drag, cogging, a cable spring, a torque-gain
error, a gauge-gain error — alone or beside a library effect, open or closed
loop, with or without noise (random draws, seeded), analyses each with the
library only and then with the right user effect added, and prints one JSON
object:

* ``called_explained``: fraction of out-of-library records called explained (goal 0);
* ``wrong_library_named``: fraction whose verdict names a library effect that is not in the record;
* ``first_term_right_form``: fraction whose first suggested term has the right form;
* ``param_rel_error``: median (and max) relative error of the user effect's fitted
  parameter once the user adds the right effect;
* ``user_in_verdict``: fraction where the added user effect is in the verdict.

    python bench/out_of_library.py [N] [SEED]
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

# name -> (enters, expression, parameter, default, bounds): the user file of these effects (spec §3.2)
EFFECTS = {
    "drag": ("hub_torque", "-c * theta_dot * abs(theta_dot)", "c", 0.001, (0.0, 1.0)),
    "cogging": ("hub_torque", "-a * sin(24 * theta)", "a", 0.005, (-0.5, 0.5)),
    "cable": ("hub_torque", "-k * theta", "k", 0.01, (-2.0, 2.0)),
    "kgain": ("delivered_torque", "-g * torque", "g", 0.05, (-0.9, 0.9)),
    "eps2gain": ("eps2", "g * eps2", "g", 0.05, (-0.9, 0.9)),
}
FILE = "".join(f"""
[effect.{name}]
enters = "{enters}"
expression = "{expr}"
params = {{ {p} = {v} }}
bounds = {{ {p} = [{lo}, {hi}] }}
""" for name, (enters, expr, p, v, (lo, hi)) in EFFECTS.items())

# name -> (parameter, value range, the §3.1 terms (expression, enters) of the right form)
PHYSICS = {
    "drag": ("c", (0.004, 0.008), {("theta_dot*abs(theta_dot)", "hub_torque")}),
    "cogging": ("a", (0.008, 0.02), {("sin(24*theta)", "hub_torque")}),
    "cable": ("k", (0.05, 0.15), {("theta", "hub_torque")}),
    "kgain": ("g", (0.15, 0.25), {("torque", "delivered_torque")}),
    "eps2gain": ("g", (0.1, 0.2), {("eps2", "eps2")}),
}
LIBRARY = ("hub_coulomb_friction:torque=0.03", "modal_damping:ratio=0.01")


def make_case(rng, rig):
    name = str(rng.choice(list(PHYSICS)))
    par, (lo, hi), forms = PHYSICS[name]
    value = float(rng.uniform(lo, hi))
    lib = [str(rng.choice(LIBRARY))] if rng.random() < 0.5 else []
    closed = bool(rng.random() < 0.5)
    noise = bool(rng.random() < 0.75)
    return dict(name=name, param=par, value=value, library=lib, closed=closed, noise=noise, forms=forms,
                seed=int(rng.integers(1 << 30)))


def record(rig, case):
    from plant.excitation import excitation
    from plant.simulate import simulate

    effects = [f"user:{case['name']}:{case['param']}={case['value']}"] + case["library"]
    if case["closed"]:
        def pd(k, t, y):
            ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
            return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))
        U = pd
    else:
        U = excitation(rig, "prbs", 12.0, amplitude=0.3, seed=case["seed"])
    return simulate(rig, U, 12.0, effects, noise=case["noise"], seed=case["seed"])


def main(n: int = 10, seed: int = 1) -> dict:
    from analysis.api import analyze
    from plant.effects import register_user
    from plant.effects.user import load_effects
    from plant.rig import load_rig

    rig = load_rig("flexarm-default")
    ues = {u.name: u for u in load_effects(FILE)}
    register_user(ues.values())
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        case = make_case(rng, rig)
        rec = record(rig, case)
        t0 = time.perf_counter()
        try:
            out = analyze(rig, rec).to_json()
            t1 = time.perf_counter()
            out2 = analyze(rig, rec, user_effects=[ues[case["name"]]], terms=False).to_json()
        except Exception as exc:  # counted, not hidden: a record the analysis cannot take
            rows.append({"case": {k: v for k, v in case.items() if k != "forms"}, "error": repr(exc)})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
            continue
        lib_ids = {e.split(":")[0] for e in case["library"]}
        wrong = [v for v in out["verdict"] if v not in lib_ids]
        terms = out.get("unexplained", {}).get("terms", []) if not out["explained"] else []
        first = (terms[0]["expression"], terms[0]["enters"]) if terms else None
        fitted = next((e["params"][case["param"]] for e in out2["effects"] if e["effect"] == f"user:{case['name']}"),
                      None)
        rows.append({"case": {k: v for k, v in case.items() if k != "forms"}, "explained": out["explained"],
                     "verdict": out["verdict"], "wrong_library": wrong, "first_term": first,
                     "first_term_right": first in case["forms"], "verdict_with_user": out2["verdict"],
                     "explained_with_user": out2["explained"], "fitted": fitted,
                     "rel_error": None if fitted is None else abs(fitted - case["value"]) / case["value"],
                     "analyze_s": round(t1 - t0, 2)})
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    n = max(len(rows), 1)
    errs = [r["rel_error"] for r in rows if r["rel_error"] is not None]
    summary = {
        "records": len(rows), "failed": len(failed), "seed": seed,
        "called_explained": sum(r["explained"] for r in rows) / n,
        "wrong_library_named": sum(bool(r["wrong_library"]) for r in rows) / n,
        "first_term_right_form": sum(r["first_term_right"] for r in rows) / n,
        "user_in_verdict": sum(r["fitted"] is not None for r in rows) / n,
        "explained_with_user": sum(r["explained_with_user"] for r in rows) / n,
        "param_rel_error_median": float(np.median(errs)) if errs else None,
        "param_rel_error_max": float(np.max(errs)) if errs else None,
        "analyze_s_median": float(np.median([r["analyze_s"] for r in rows])),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10, int(sys.argv[2]) if len(sys.argv) > 2 else 1)
