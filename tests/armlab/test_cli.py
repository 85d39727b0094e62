"""``armlab modes`` and ``armlab simulate`` (armlab/plant_cli.py), in-process and once as a real command.

In-process runs call ``armlab.cli.main([...])`` and read stdout/stderr with
capsys; user errors must give exit status 2 and one line on stderr naming
what is wrong.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from armlab.cli import main
from plant.measurement import check_against_rig, read_csv, record_from_arrays
from plant.rig import builtin_rig_path, load_rig

ARM_COLUMNS = ["t", "torque", "theta", "theta_dot", "eps1", "eps2", "eps3"]
SCARA_COLUMNS = ["t", "tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot"]


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(code: int, err: str, command: str, *words: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"armlab {command}: error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture
def rig_file(tmp_path):
    def make(name: str, **replace: str) -> Path:
        text = builtin_rig_path(name).read_text(encoding="utf-8")
        for old, new in replace.items():
            assert old in text
            text = text.replace(old, new, 1)
        p = tmp_path / f"{name}-edited.toml"
        p.write_text(text, encoding="utf-8")
        return p
    return make


# --------------------------------------------------------------------------- modes
# References: the spec's and physics-notes §2's numbers (the exact hub-free 9.423, 25.145, 49.599 Hz;
# the hub-locked 2.08, 15.2, 45.2 Hz; 2 clamped-free modes give 25.72 Hz), not our code.
def test_modes_json(capsys):
    code, out, err = run(capsys, "modes", "--rig", "flexarm-default", "--json")
    assert code == 0
    assert len(out.strip().splitlines()) == 1  # one JSON object
    d = json.loads(out)
    assert isinstance(d, dict)
    # the default structure (issue 14): 2 pinned-free modes, the exact hub-free modes
    assert d["rig"] == "flexarm-default" and d["modes"] == 2 and d["boundary"] == "pinned-free"
    assert d["structure"]["pinned"] == [] and "pinned-free" in d["structure"]["reason"]
    assert d["frequencies_hz"] == pytest.approx([9.423, 25.145], abs=1e-3)
    assert d["beta_l"] == pytest.approx([3.3097, 5.4066], abs=1e-4)
    assert d["system_frequencies_hz"] == pytest.approx([9.4232, 25.1454], abs=1e-4)
    fr, lk = d["hub_free"], d["hub_locked"]
    assert fr["exact_hz"] == pytest.approx([9.4232, 25.1454], abs=1e-4)
    assert max(abs(e) for e in fr["error_percent"]) < 1e-4
    assert lk["exact_hz"] == pytest.approx([2.0794, 15.205], abs=1e-3)
    # the pinned-free set's hub-locked values are Ritz values: above the exact ones
    assert all(e > 0 for e in lk["error_percent"])
    assert lk["error_percent"] == pytest.approx([100 * (m / x - 1) for m, x in zip(lk["model_hz"], lk["exact_hz"])])


def test_modes_clamped_free_pinned_by_the_file_shows_its_error(capsys, rig_file):
    p = rig_file("flexarm-default", **{'boundary = "auto"': 'boundary = "clamped-free"'})
    code, out, _ = run(capsys, "modes", "--rig", str(p), "--json")
    assert code == 0
    d = json.loads(out)
    assert d["boundary"] == "clamped-free" and d["structure"]["pinned"] == ["boundary"]
    assert d["frequencies_hz"] == pytest.approx([2.08, 15.2], abs=0.01)
    assert d["beta_l"] == pytest.approx([1.5548, 4.2043], abs=1e-4)
    f1, f2 = d["system_frequencies_hz"]  # the spec's values, to their printed digits
    assert f1 == pytest.approx(9.430, abs=5e-4) and f2 == pytest.approx(25.72, abs=5e-3)
    assert d["hub_free"]["exact_hz"] == pytest.approx([9.4232, 25.1454], abs=1e-4)
    assert d["hub_free"]["error_percent"][1] == pytest.approx(100 * (25.723 / 25.1454 - 1), abs=0.01)
    assert max(abs(e) for e in d["hub_locked"]["error_percent"]) < 1e-4  # exact for a braked hub


def test_modes_three(capsys, rig_file):
    code, out, _ = run(capsys, "modes", "--rig", "flexarm-default", "--json", "--modes", "3")
    assert code == 0
    d = json.loads(out)
    assert len(d["frequencies_hz"]) == len(d["beta_l"]) == len(d["system_frequencies_hz"]) == 3
    assert d["frequencies_hz"] == pytest.approx([9.423, 25.145, 49.599], abs=1e-3)
    assert d["system_frequencies_hz"] == pytest.approx(d["frequencies_hz"], rel=1e-9)
    assert d["hub_free"]["exact_hz"][2] == pytest.approx(49.5986, abs=1e-4)
    # the mode set does not depend on how many are asked for
    code, out2, _ = run(capsys, "modes", "--rig", "flexarm-default", "--json")
    assert json.loads(out2)["beta_l"] == pytest.approx(d["beta_l"][:2], rel=1e-12)
    p = rig_file("flexarm-default", **{'boundary = "auto"': 'boundary = "clamped-free"'})
    _, out3, _ = run(capsys, "modes", "--rig", str(p), "--json", "--modes", "3")
    d3 = json.loads(out3)
    assert d3["beta_l"] == pytest.approx([1.555, 4.204, 7.249], abs=1e-3)  # spec §1
    assert d3["system_frequencies_hz"][2] == pytest.approx(49.69, abs=0.01)


def test_modes_text_table_matches_the_json(capsys):
    _, out_json, _ = run(capsys, "modes", "--rig", "flexarm-default", "--json")
    d = json.loads(out_json)
    code, out, _ = run(capsys, "modes", "--rig", "flexarm-default")
    assert code == 0
    lines = out.strip().splitlines()
    assert "pinned-free" in lines[0] and lines[1].startswith("structure:")
    assert "βL" in lines[2] and "hub-free model" in lines[2] and "exact" in lines[2] and "hub-locked" in lines[2]
    rows = [ln.replace("Hz", "").replace("%", "").split() for ln in lines[3:5]]
    for i, row in enumerate(rows):
        assert int(row[0]) == i + 1
        assert float(row[1]) == pytest.approx(d["beta_l"][i], abs=1e-6)
        assert float(row[2]) == pytest.approx(d["hub_free"]["model_hz"][i], abs=1e-4)
        assert float(row[3]) == pytest.approx(d["hub_free"]["exact_hz"][i], abs=1e-4)
        assert float(row[4]) == pytest.approx(d["hub_free"]["error_percent"][i], abs=1e-4)
        assert float(row[5]) == pytest.approx(d["hub_locked"]["model_hz"][i], abs=1e-4)
        assert float(row[6]) == pytest.approx(d["hub_locked"]["exact_hz"][i], abs=1e-4)
        assert float(row[7]) == pytest.approx(d["hub_locked"]["error_percent"][i], abs=1e-4)
    assert not out.lstrip().startswith("{")


def test_modes_on_a_scara_is_exit_2(capsys):
    code, out, err = run(capsys, "modes", "--rig", "chula2-default")
    assert out == ""
    assert_user_error(code, err, "modes", "chula2-default", "scara", "flexible_arm")


def test_modes_missing_file_is_exit_2(capsys, tmp_path):
    missing = tmp_path / "nope.toml"
    code, out, err = run(capsys, "modes", "--rig", str(missing), "--json")
    assert out == ""
    assert_user_error(code, err, "modes", str(missing), "no such file")


def test_modes_bad_rig_file_is_exit_2(capsys, rig_file):
    p = rig_file("flexarm-default", **{"length = 0.9 ": "length = -0.9 "})
    code, _, err = run(capsys, "modes", "--rig", str(p))
    assert_user_error(code, err, "modes", str(p), "arm.length = -0.9", "> 0")


@pytest.mark.parametrize("n", ["0", "11", "-1"])
def test_modes_count_out_of_range_is_exit_2(capsys, n):
    code, out, err = run(capsys, "modes", "--rig", "flexarm-default", "--modes", n)
    assert out == ""
    assert_user_error(code, err, "modes", f"--modes = {n}")


def test_no_command_prints_help_and_exit_2(capsys):
    code, out, _ = run(capsys)
    assert code == 2 and "modes" in out and "simulate" in out


# --------------------------------------------------------------------------- simulate
def simulate(capsys, tmp_path, *extra, rig="flexarm-default", inp="chirp", duration="0.2",
             name="out.csv") -> tuple[int, Path, str]:
    out = tmp_path / name
    code, stdout, err = run(capsys, "simulate", "--rig", str(rig), "--input", inp, "--duration", duration,
                            "--out", str(out), *extra)
    return code, out, err


@pytest.mark.parametrize("rig, columns", [("flexarm-default", ARM_COLUMNS), ("chula2-default", SCARA_COLUMNS)])
@pytest.mark.parametrize("inp", ["step", "chirp", "prbs", "pulses"])
def test_simulate_writes_a_spec_measurement_file(capsys, tmp_path, rig, columns, inp):
    code, out, err = simulate(capsys, tmp_path, rig=rig, inp=inp)
    assert code == 0, err
    rec = read_csv(out)
    names = ["t", *rec.columns]
    assert names[:len(columns)] == columns
    extra = names[len(columns):]
    if rig == "chula2-default":
        assert extra == []
    else:
        assert all(c.startswith("q") and c[1:].isdigit() for c in extra)  # optional modal coordinates
    assert rec.n == 200 and rec.rate == pytest.approx(1000.0)
    assert rec.t[0] == 0.0
    check_against_rig(rec, load_rig(rig))
    assert rec.meta["rig"] == rig and rec.meta["input"] == inp and rec.meta["seed"] == "0"
    u = rec["torque"] if rig == "flexarm-default" else rec["tau1"]
    assert np.any(u != 0.0)
    assert "wrote 200 samples" in err


def test_simulate_is_reproducible_with_a_seed(capsys, tmp_path):
    runs = {}
    for name, seed in (("a.csv", "7"), ("b.csv", "7"), ("c.csv", "8")):
        code, out, _ = simulate(capsys, tmp_path, "--seed", seed, inp="prbs", name=name)
        assert code == 0
        runs[name] = out.read_bytes()
    assert runs["a.csv"] == runs["b.csv"]
    assert runs["a.csv"] != runs["c.csv"]
    a, c = read_csv(tmp_path / "a.csv"), read_csv(tmp_path / "c.csv")
    assert not np.array_equal(a["theta_dot"], c["theta_dot"])  # different noise


def test_simulate_scara_seed(capsys, tmp_path):
    outs = []
    for name, seed in (("a.csv", "1"), ("b.csv", "1"), ("c.csv", "2")):
        code, out, _ = simulate(capsys, tmp_path, "--seed", seed, rig="chula2-default", name=name)
        assert code == 0
        outs.append(read_csv(out))
    np.testing.assert_array_equal(outs[0]["theta1_dot"], outs[1]["theta1_dot"])
    assert not np.array_equal(outs[0]["theta1_dot"], outs[2]["theta1_dot"])


def test_simulate_no_noise_is_seed_independent(capsys, tmp_path):
    code, a, _ = simulate(capsys, tmp_path, "--no-noise", "--seed", "1", name="a.csv")
    code2, b, _ = simulate(capsys, tmp_path, "--no-noise", "--seed", "2", name="b.csv")
    assert code == code2 == 0
    ra, rb = read_csv(a), read_csv(b)
    for c in ra.columns:
        np.testing.assert_array_equal(ra[c], rb[c])


def test_simulate_input_from_a_file(capsys, tmp_path):
    t = np.arange(20) / 100.0                        # 100 Hz, held onto the 1 kHz grid
    torque = 0.05 * np.arange(20) - 0.4
    src = tmp_path / "input.csv"
    record_from_arrays(t, {"torque": torque, "note": np.ones(20)}).write_csv(src)
    code, out, err = simulate(capsys, tmp_path, inp=str(src))
    assert code == 0, err
    rec = read_csv(out)
    np.testing.assert_allclose(rec["torque"], np.repeat(torque, 10), rtol=0, atol=1e-12)
    assert rec.meta["input"] == str(src)


def test_simulate_scara_input_from_a_file(capsys, tmp_path):
    t = np.arange(200) / 1000.0
    cols = {"tau1": np.full(200, 3.0), "tau2": np.linspace(-1, 1, 200), "f3": np.full(200, 19.62)}
    src = tmp_path / "scara-input.csv"
    record_from_arrays(t, cols).write_csv(src)
    code, out, err = simulate(capsys, tmp_path, inp=str(src), rig="chula2-default")
    assert code == 0, err
    rec = read_csv(out)
    for c, v in cols.items():
        np.testing.assert_allclose(rec[c], v, atol=1e-9)


def test_simulate_input_file_without_the_rig_inputs(capsys, tmp_path):
    src = tmp_path / "input.csv"
    record_from_arrays(np.arange(5) / 1000.0, {"tau1": np.zeros(5)}).write_csv(src)
    code, _, err = simulate(capsys, tmp_path, inp=str(src))
    assert_user_error(code, err, "simulate", "torque", str(src))


def test_simulate_rig_file_with_two_gauges(capsys, tmp_path, rig_file):
    p = rig_file("flexarm-default", **{"positions = [0.05, 0.25, 0.50]": "positions = [0.1, 0.4]"})
    code, out, err = simulate(capsys, tmp_path, rig=p)
    assert code == 0, err
    rec = read_csv(out)
    assert rec.strain_columns() == ["eps1", "eps2"]
    check_against_rig(rec, load_rig(p))


def test_simulate_to_stdout(capsys):
    from plant.measurement import parse_csv

    code, out, err = run(capsys, "simulate", "--rig", "flexarm-default", "--input", "step",
                         "--duration", "0.05", "--out", "-")
    assert code == 0
    rec = parse_csv(out)
    assert rec.n == 50 and ["t", *rec.columns][:7] == ARM_COLUMNS


def test_simulate_with_an_effect(capsys, tmp_path):
    base_code, base, _ = simulate(capsys, tmp_path, "--no-noise", inp="step", name="base.csv")
    code, out, err = simulate(capsys, tmp_path, "--no-noise", "--effect", "hub_viscous_friction:coefficient=0.05",
                              "--effect", "gauge_offset:offsets=1e-5;0;-1e-5", inp="step", name="eff.csv")
    assert base_code == code == 0, err
    b, e = read_csv(base), read_csv(out)
    np.testing.assert_array_equal(b["torque"], e["torque"])
    assert np.max(np.abs(e["theta"])) < np.max(np.abs(b["theta"]))       # friction slows the hub
    np.testing.assert_allclose(e["eps1"][:1] - b["eps1"][:1], 1e-5, rtol=1e-6)  # offset from the start
    assert "hub_viscous_friction" in e.meta["effects"] and "gauge_offset" in e.meta["effects"]


@pytest.mark.parametrize("effect, words", [
    ("bogus_effect:x=1", ["'bogus_effect'", "unknown", "hub_coulomb_friction"]),
    ("hub_coulomb_friction:force=0.1", ["'force'", "unknown parameter", "torque"]),
    ("hub_coulomb_friction:torque=abc", ["torque", "'abc'", "not a number"]),
    ("hub_coulomb_friction:torque=100", ["torque = 100", "physical range"]),
    ("hub_coulomb_friction", ["'torque'", "missing"]),
    ("hub_coulomb_friction:torque", ["'torque'", "param=value"]),
    ("gauge_offset:offsets=1e-5;0", ["offsets", "3 values"]),
    ("joint_viscous_friction:coefficients=1;1;1", ["'joint_viscous_friction'", "flexible_arm"]),
])
def test_simulate_bad_effect_is_exit_2(capsys, tmp_path, effect, words):
    code, out, err = simulate(capsys, tmp_path, "--effect", effect)
    assert_user_error(code, err, "simulate", *words)
    assert not out.exists()


def test_simulate_same_effect_twice_is_exit_2(capsys, tmp_path):
    code, _, err = simulate(capsys, tmp_path, "--effect", "hub_viscous_friction:coefficient=0.01",
                            "--effect", "hub_viscous_friction:coefficient=0.02")
    assert_user_error(code, err, "simulate", "'hub_viscous_friction'", "twice")


@pytest.mark.parametrize("args, words", [
    (["--duration", "0"], ["duration"]),
    (["--duration", "-1"], ["duration"]),
    (["--duration", "nan"], ["duration"]),
    (["--input", "no-such-input.csv"], ["no-such-input.csv", "no such file"]),
    (["--rig", "no-such-rig"], ["no-such-rig", "built-in"]),
])
def test_simulate_bad_arguments_are_exit_2(capsys, tmp_path, args, words):
    argv = {"--rig": "flexarm-default", "--input": "step", "--duration": "0.1", "--out": str(tmp_path / "x.csv")}
    for k, v in zip(args[::2], args[1::2]):
        argv[k] = v
    code, _, err = run(capsys, "simulate", *[x for kv in argv.items() for x in kv])
    assert_user_error(code, err, "simulate", *words)


def test_simulate_unwritable_output_is_exit_2(capsys, tmp_path):
    code, out, err = simulate(capsys, tmp_path, name="no-such-dir/out.csv")
    assert code == 2
    last = err.strip().splitlines()[-1]
    assert last.startswith("armlab simulate: error: --out ") and "no-such-dir" in last


# --------------------------------------------------------------------------- the installed command
def _armlab_exe() -> str:
    exe = Path(sys.executable).with_name("armlab")
    found = str(exe) if exe.exists() else shutil.which("armlab")
    if not found:
        pytest.fail("the console script 'armlab' is not installed (pip install -e .)")
    return found


def test_console_script(tmp_path):
    exe = _armlab_exe()
    env = dict(os.environ)
    ok = subprocess.run([exe, "modes", "--rig", "flexarm-default", "--json"], capture_output=True, text=True,
                        env=env, timeout=120, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["beta_l"] == pytest.approx([3.3097, 5.4066], abs=1e-4)  # pinned-free: the default
    bad = subprocess.run([exe, "modes", "--rig", "chula2-default"], capture_output=True, text=True,
                         env=env, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and bad.stdout == ""
    assert len(bad.stderr.strip().splitlines()) == 1 and "scara" in bad.stderr
    sim = subprocess.run([exe, "simulate", "--rig", "chula2-default", "--input", "step", "--duration", "0.1",
                          "--out", "s.csv"], capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    rec = read_csv(tmp_path / "s.csv")
    assert ["t", *rec.columns] == SCARA_COLUMNS and rec.n == 100


@pytest.mark.parametrize("rig,inp", [("flexarm-default", "closed-steps"), ("chula2-default", "closed-bang")])
def test_simulate_closed_loop_excitations(tmp_path, rig, inp):
    """Closed-loop records (setpoint steps under a controller), the excitation a lab uses most."""
    from plant.measurement import check_against_rig, read_csv
    from plant.rig import load_rig

    out = tmp_path / "cl.csv"
    assert main(["simulate", "--rig", rig, "--input", inp, "--duration", "5", "--out", str(out), "--seed", "3"]) == 0
    rec = read_csv(out)
    check_against_rig(rec, load_rig(rig))
    moving = rec["theta"] if rig.startswith("flexarm") else rec["theta1"]
    assert np.ptp(moving) > 0.2  # the controller followed the setpoint steps
