"""`armlab analyze` and `armlab modeshapes`: the spec §3 contract and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from armlab.cli import main
from plant.excitation import excitation
from plant.rig import load_rig
from plant.simulate import simulate

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


def pd(k, t, y):
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))


@pytest.fixture(scope="module")
def coulomb_csv(tmp_path_factory):
    p = tmp_path_factory.mktemp("an") / "coulomb.csv"
    simulate(ARM, pd, 6.0, ["hub_coulomb_friction:torque=0.05"], seed=7).write_csv(p)
    return p


def test_json_contract(coulomb_csv, capsys):
    assert main(["analyze", "--rig", "flexarm-default", "--data", str(coulomb_csv), "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)  # exactly one JSON object on stdout
    assert "%" in cap.err and "done" in cap.err  # progress on stderr
    assert out["rig"] == "flexarm-default"
    for part in ("baseline", "final"):
        ch = out[part]["channels"]
        assert set(ch) == {"theta", "theta_dot", "eps1", "eps2", "eps3"}
        for v in ch.values():
            assert math.isclose(v["fit_percent"], 100 * (1 - v["nrmse"]), abs_tol=1e-2)
    cands = out["candidates"]
    assert len(cands) == 12 and [c["effect"] for c in cands][0] == "hub_coulomb_friction"
    errs = [c["error_reduction"] for c in cands]
    assert errs == sorted(errs, reverse=True) and all(0 <= e <= 1 for e in errs)
    for c in cands:
        assert set(c) >= {"effect", "params", "error_reduction", "significant", "explanation"}
        assert isinstance(c["explanation"], str) and len(c["explanation"]) > 80
    assert out["verdict"] == ["hub_coulomb_friction"]
    assert cands[0]["significant"] is True
    assert out["effects"][0]["params"]["torque"] == pytest.approx(0.05, rel=0.1)
    assert "sign of θ̇" in cands[0]["explanation"] and "Coulomb" in cands[0]["explanation"]
    assert out["final"]["cost"] < out["baseline"]["cost"]
    assert [s["step"] for s in out["ladder"]] == ["nominal", "hub_coulomb_friction"]
    assert out["ladder"][1]["fit_percent"] > out["ladder"][0]["fit_percent"]


def test_text_output(coulomb_csv, capsys):
    assert main(["analyze", "--rig", "flexarm-default", "--data", str(coulomb_csv)]) == 0
    out = capsys.readouterr().out
    assert "verdict: hub_coulomb_friction" in out and "Coulomb friction" in out
    assert "free run from" in out and "judged from" in out


def test_unexplained_records_say_so(coulomb_csv, capsys):
    from analysis.api import analyze
    from plant.measurement import read_csv

    j = analyze(ARM, read_csv(coulomb_csv)).to_json()
    assert j["explained"] is True and "unexplained" not in j


def _write(tmp_path, rec, name="d.csv"):
    p = tmp_path / name
    rec.write_csv(p)
    return p


@pytest.mark.parametrize("case,needle", [
    ("kind", "missing column"),
    ("channel", "missing column 'eps3'"),
    ("short", "too short"),
    ("quiet", "too quiet"),
    ("rate", "sample rate"),
])
def test_bad_input_is_a_clear_error(tmp_path, capsys, case, needle):
    if case == "kind":
        rec = simulate(SCARA, excitation(SCARA, "chirp", 3.0), 3.0)
    elif case == "channel":
        full = simulate(ARM, pd, 3.0)
        rec = type(full)(full.t, {k: v for k, v in full.columns.items() if k != "eps3"}, {})
    elif case == "short":
        rec = simulate(ARM, pd, 1.0)
    elif case == "quiet":
        rec = simulate(ARM, np.zeros(3000), 3.0, noise=False)
    else:
        full = simulate(ARM, pd, 3.0)
        rec = type(full)(full.t * 2, dict(full.columns), {})
    p = _write(tmp_path, rec)
    assert main(["analyze", "--rig", "flexarm-default", "--data", str(p), "--json"]) == 2
    cap = capsys.readouterr()
    assert needle in cap.err and cap.out == ""
    if case == "kind":
        assert "scara" in cap.err


def test_non_uniform_time_names_the_line(tmp_path, capsys):
    rec = simulate(ARM, pd, 3.0)
    text = rec.to_csv_text().splitlines()
    hdr = next(i for i, ln in enumerate(text) if ln.startswith("t,"))
    parts = text[hdr + 500].split(",")
    parts[0] = str(float(parts[0]) + 0.0004)
    text[hdr + 500] = ",".join(parts)
    p = tmp_path / "nu.csv"
    p.write_text("\n".join(text) + "\n")
    assert main(["analyze", "--rig", "flexarm-default", "--data", str(p)]) == 2
    err = capsys.readouterr().err
    assert "non-uniform time" in err and f"line {hdr + 1 + 500}" in err


def test_modeshapes_cli(capsys):
    assert main(["modeshapes", "--table", "B01", "--rig", "flexarm-default"]) == 0
    out = capsys.readouterr().out
    assert "B01" in out and "0.300023" in out and "0.299063" in out
    assert main(["modeshapes", "--table", "B05", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["mode"] == 2 and len(row["trials"]) == 25
    assert row["theory_error_percent"][1] == pytest.approx(100 * (row["measured_mean"][1] - row["theory"][1])
                                                           / row["theory"][1])
    assert main(["modeshapes", "--table", "B99"]) == 2


def test_long_records_are_analysed_on_their_most_excited_minute():
    from analysis.api import MAX_SECONDS, _most_excited

    quiet = simulate(ARM, np.zeros(70_000), 70.0, noise=True, seed=1)
    u = quiet["torque"].copy()
    u[40_000:52_000] = excitation(ARM, "pulses", 12.0)
    rec = type(quiet)(quiet.t, {**quiet.columns, "torque": u}, {})
    span, note = _most_excited(rec, ARM)
    assert span.duration == pytest.approx(MAX_SECONDS, abs=0.01)
    assert span.t[0] <= 40.0 and span.t[-1] >= 51.99 and "most" in note["reason"]
