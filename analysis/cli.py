"""``armlab analyze`` (spec §3) and ``armlab modeshapes``."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser("analyze", help="compare model and measurement; find the missing physical effects",
                       description="Compare the rig's model with a measurement file, rank the effects of the "
                                   "library by how much of the error each removes, and say which are present "
                                   "(shared/spec/rig-and-data.md §3). Progress on stderr, result on stdout.")
    a.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    a.add_argument("--data", required=True, help="measurement CSV (spec format)")
    a.add_argument("--json", action="store_true", help="print the result as one JSON object")
    a.add_argument("--workers", type=int, default=2, help="parallel model runs (default 2)")
    a.add_argument("--effects", action="append", default=[], metavar="FILE.toml",
                   help="user effects (spec §3.2), fitted and ranked with the library as user:NAME; repeatable")
    a.add_argument("--no-terms", action="store_true",
                   help="skip the search for the form of a missing term when the record is not explained")
    a.set_defaults(func=run_analyze)

    m = sub.add_parser("modeshapes", help="the thesis's measured mode shapes against the model's, per point")
    m.add_argument("--table", action="append", help="measured table, e.g. B01 (repeatable; default: all 14)")
    m.add_argument("--rig", help="also compare with this rig's assumed-mode shapes")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=run_modeshapes)


def _progress(frac: float, msg: str) -> None:
    print(f"[{100 * frac:5.1f} %] {msg}", file=sys.stderr, flush=True)


def run_analyze(args: argparse.Namespace) -> int:
    from analysis.api import analyze
    from plant.measurement import read_csv
    from plant.rig import load_rig

    from plant.effects.user import load_effect_file

    rig = load_rig(args.rig)
    user = [ue for f in args.effects for ue in load_effect_file(f, rig.kind)]
    rec = read_csv(args.data)
    res = analyze(rig, rec, progress=_progress, workers=max(1, args.workers), user_effects=user,
                  terms=not args.no_terms)
    out = res.to_json()
    if args.json:
        json.dump(out, sys.stdout, allow_nan=False, default=float)
        sys.stdout.write("\n")
        return 0
    print(f"rig {out['rig']}: {out['model'].get('nominal', rig.kind)}; {out['model']['metric']}")
    print("baseline fit %: " + ", ".join(f"{c} {v['fit_percent']:.1f}" for c, v in out["baseline"]["channels"].items()))
    print("candidates (best first):")
    for c in out["candidates"]:
        mark = "*" if c["effect"] in out["verdict"] else " "
        print(f" {mark} {c['effect']:24s} removes {100 * c['error_reduction']:5.1f} %  {c['params']}")
    if out["verdict"]:
        print(f"verdict: {', '.join(out['verdict'])}")
    else:
        print("verdict: nothing from the library" + (" (the nominal model explains the data within its noise)"
                                                     if out["explained"] else ""))
    if not out["explained"]:
        u = out["unexplained"]
        print(u["text"])
        for t in u["terms"]:
            sd = "" if t["uncertainty"] is None else f" ± {t['uncertainty']:.2g}"
            print(f"  term {t['coefficient']:.4g}{sd} · {t['expression']} into {t['enters']}: removes "
                  f"{100 * t['error_reduction']:.0f} % of what is left ({t['physics']})")
    for c in out["candidates"]:
        if c["effect"] in out["verdict"]:
            print(f"\n{c['effect']}: {c['explanation']}")
    print("final fit %: " + ", ".join(f"{c} {v['fit_percent']:.1f}" for c, v in out["final"]["channels"].items()))
    j = out["judgement"]
    fr = j["free_run"]
    print(f"free run from {j['startup']['to_s']:.2f} s (initial state and fitted parameters re-estimated), "
          "RMS × the noise: " + ", ".join(f"{c} {v:.2f}" for c, v in fr["channels"].items())
          + ("" if fr["within_noise"] else f"; leaves the noise band ({fr['peak_ratio']:.0f}× at worst)"))
    lead = j.get("free_run_lead")
    if lead:
        print(f"the free run pointed to {lead['effect']} ({', '.join(f'{k} {v:.3g}' for k, v in lead['params'].items())}): "
              + ("fitted with the verdict and kept" if lead["adopted"] else "not kept (see the text above)"))
    print(f"judged from {j['startup']['to_s']:.2f} s: {j['startup']['reason']}")
    return 0


def run_modeshapes(args: argparse.Namespace) -> int:
    from analysis.modeshapes import all_tables, compare
    from plant.errors import InputError
    from plant.rig import load_rig

    rig = load_rig(args.rig) if args.rig else None
    if rig is not None and rig.kind != "flexible_arm":
        raise InputError(f"rig {rig.name!r} is a {rig.kind}; mode shapes need a flexible_arm rig")
    names = args.table or all_tables()
    try:
        rows = [compare(n, rig) for n in names]
    except KeyError as exc:
        raise InputError(str(exc.args[0])) from None
    if args.json:
        json.dump(rows if len(rows) > 1 else rows[0], sys.stdout)
        sys.stdout.write("\n")
        return 0
    for r in rows:
        print(f"{r['table']} {r['arm']}, {'tip mass' if r['tip_mass'] else 'no tip mass'}, mode {r['mode']} "
              f"(25 trials, normalised at point 3, ξ = {', '.join(f'{x:g}' for x in r['xi'])})")
        print(f"  {'point':>5} {'measured':>12} {'± sd':>10} {'theory':>12} {'error':>11} {'error %':>8}")
        for k in range(3):
            pct = r["theory_error_percent"][k]
            print(f"  {k + 1:>5} {r['measured_mean'][k]:>12.6g} {r['measured_std'][k]:>10.2g} {r['theory'][k]:>12.6g} "
                  f"{r['theory_error'][k]:>+11.3g} {'' if pct is None else f'{pct:+.2f}':>8}")
        o = r["own_arm"]
        print(f"  its own arm (η = {o['eta']:.3g} ± {o['eta_sd']:.2g}" + (f", μ = {o['mu']:.3g} ± {o['mu_sd']:.2g}"
              if r["tip_mass"] else "") + f"; {o['hub']}): point 2 {o['shape'][1]:.5g}, "
              f"z = {o['z_point2']:+.1f}{'  FLAGGED (|z| > 3)' if o['flagged'] else ''}")
        if rig is not None:
            for b, v in r["model"].items():
                print(f"  {rig.name} {b}: " + ", ".join(f"{s:.5g} ({e:+.3g})" for s, e in zip(v["shape"], v["error"])))
    if rows:
        print(rows[0]["own_arm"]["note"])
    return 0
