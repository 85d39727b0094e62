"""``armlab identify``: characterise the rig from one experiment (issue 9)."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="natural frequencies, damping, mode shapes, motor, friction; rig corrections",
                       description="Identify the rig from one experiment — a free vibration, a torque sweep/PRBS or "
                                   "a slow torque ramp in both directions, chosen from what the record holds — "
                                   "compare with the rig file's model and propose rig-file corrections "
                                   "(docs/identify.md).")
    p.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    p.add_argument("--data", required=True, help="measurement CSV (spec format)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--method", default="auto", choices=("auto", "free", "sweep", "ramp"),
                   help="which experiment the record is (default: from the record)")
    p.add_argument("--hub", default="auto", choices=("auto", "free", "locked"),
                   help="free vibration: was the hub free or locked (default: from the hub rate)")
    p.add_argument("--structure", default="auto", choices=("auto", "motor", "arm"),
                   help="sweep: fit the seed's motor structure or the arm's (default: from the low-frequency phase)")
    p.add_argument("--write-rig", metavar="PATH",
                   help="write the rig file with the best proposed correction applied to PATH")
    p.set_defaults(func=run_identify)


def _f(v, fmt: str = ".4g") -> str:
    return "—" if v is None else format(v, fmt)


def run_identify(args: argparse.Namespace) -> int:
    from analysis.identify import identify
    from plant.errors import InputError
    from plant.measurement import read_csv
    from plant.rig import dumps_rig, load_rig, with_values

    rig = load_rig(args.rig)
    rec = read_csv(args.data)
    out = identify(rig, rec, method=args.method, hub=args.hub, structure=args.structure)
    props = out["corrections"]["proposals"]
    if args.write_rig:
        if not props:
            raise InputError(f"--write-rig {args.write_rig}: no correction proposed; nothing to write")
        try:
            with open(args.write_rig, "w", encoding="utf-8") as f:
                f.write(dumps_rig(with_values(rig, props[0]["updates"])))
        except OSError as exc:
            raise InputError(f"--write-rig {args.write_rig}: cannot write: {exc.strerror or exc}") from None
    if args.json:
        json.dump(out, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    m = out["method"]
    print(f"rig {out['rig']} ({out['rig_digest']}): {m} — {out['method_reason']}")
    sec = out[m]
    if m == "free":
        print(f"segment {sec['segment']['t_start']:.3f}–{sec['segment']['t_end']:.3f} s, hub {sec['hub']} "
              f"({sec['hub_reason']}); resolution {sec['resolution_hz']:.3g} Hz, bin {sec['bin_hz']:.2g} Hz")
        print(f"  {'mode':>4} {'f (Hz)':>10} {'± sd':>8} {'model':>9} {'err %':>7} {'zeta':>8} {'half-pow':>8} "
              f"{'log-dec':>8} {'SNR dB':>6}")
        for md in sec["modes"]:
            print(f"  {md['index']:>4} {md['f_hz']:>10.5g} {_f(md['f_sd_hz'], '.2g'):>8} {_f(md['model_f_hz']):>9} "
                  f"{_f(md['error_percent'], '+.3f'):>7} {md['zeta']:>8.4f} {_f(md['zeta_half_power'], '.4f'):>8} "
                  f"{_f(md['zeta_log_decrement'], '.4f'):>8} {md['snr_db']:>6.1f}")
        for s in sec["shapes"]:
            if s["model"] is not None:
                print(f"  shape {s['mode']}: measured {', '.join(f'{v:+.3f}' for v in s['measured'])}; model "
                      f"{', '.join(f'{v:+.3f}' for v in s['model'])}; MAC {s['mac']:.4f}")
    elif m == "sweep":
        fit = sec["fit"]
        print(f"structure {fit['structure']} ({fit['structure_rule']}); fit {fit['fit_percent']:.1f} %, "
              f"{fit['rms_db']:.2f} dB / {fit['rms_deg']:.1f}° rms over {fit['frequencies_used']} frequencies")
        for q in fit["poles"]:
            if q["im"] >= 0:
                print(f"  pole  {q['re']:>11.5g} {'±' if q['im'] else ' '}{abs(q['im']):>9.5g}j  "
                      f"{q['f_hz']:>9.4g} Hz  ζ {q['zeta']:.3f}  {q['label']}")
        for q in fit["zeros"]:
            if q["im"] >= 0:
                print(f"  zero  {q['re']:>11.5g} ±{q['im']:>9.5g}j  {q['f_hz']:>9.4g} Hz  ζ {q['zeta']:.3f}  {q['label']}")
        if "motor" in fit and "amplifier_pole_per_s" in fit["motor"]:
            mo = fit["motor"]
            print(f"  amplifier pole {mo['amplifier_pole_per_s']:.4g}/s, motor poles "
                  f"{', '.join(f'{v:.4g}' for v in mo['motor_poles_per_s'])}/s (datasheet "
                  f"{', '.join(f'{v:.4g}' for v in mo['nominal_motor_poles_per_s'])}/s with the rotor alone)")
    else:
        for k, v in sec["parameters"].items():
            print(f"  {k:>8} = {v['value']:.5g} ± {v['ci95']:.2g} {v['unit']} (95 %)"
                  + (f"; model {v['model']:.5g} ({v['error_percent']:+.2f} %)" if "model" in v else ""))
    if out["comparison"]:
        print("measured vs the rig file's model:")
        for c in out["comparison"]:
            print(f"  {c['quantity']:>16}: {c['measured']:.5g} ± {_f(c['sd'], '.2g')} {c['unit']}, model "
                  f"{_f(c['model'], '.5g')} ({_f(c['error_percent'], '+.2f')} %)")
    cor = out["corrections"]
    if cor["note"]:
        print(cor["note"])
    for i, pr in enumerate(props):
        print(f"{'proposed' if i == 0 else '    or'}: {pr['text']}")
    for e in cor["effects"]:
        print(f"effect: {e['effect']} — {e['text']}")
    for w in out["warnings"]:
        print(f"warning: {w}")
    if args.write_rig and props:
        print(f"wrote {args.write_rig} with {', '.join(f'{k} = {v:g}' for k, v in props[0]['updates'].items())}")
    return 0
