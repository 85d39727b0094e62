"""identify(): method choice, bad input as InputError naming field and rule, the CLI, JSON shape."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.identify import IdentifyError, choose_method, identify
from armlab.cli import main
from idhelp import RIG, N, record_from
from plant.errors import InputError, MeasurementError
from plant.rig import load_rig


def test_method_is_chosen_from_the_record(free_records, locked_record, ramp_record):
    assert choose_method(free_records[0.01, 1])[0] == "free"
    assert choose_method(locked_record)[0] == "free"
    assert choose_method(ramp_record)[0] == "ramp"
    rng = np.random.default_rng(0)
    prbs = np.repeat(rng.choice([-0.2, 0.2], N // 5), 5)
    assert choose_method(record_from({"torque": prbs, "theta_dot": np.zeros(N)}))[0] == "sweep"
    slow_one_sign = 0.1 * np.sin(np.linspace(0, math.pi, N)) + 0.2
    with pytest.raises(IdentifyError, match="cannot tell"):
        choose_method(record_from({"torque": slow_one_sign, "theta": np.zeros(N)}))


def test_bad_options_and_records_name_what_is_wrong(free_records):
    rec = free_records[0.01, 1]
    with pytest.raises(InputError, match="method = 'fft': must be one of auto, free, sweep, ramp"):
        identify(RIG, rec, method="fft")
    with pytest.raises(InputError, match="hub = 'maybe'"):
        identify(RIG, rec, hub="maybe")
    with pytest.raises(InputError, match="rig.kind"):
        identify(load_rig("chula2-default"), rec)
    with pytest.raises(MeasurementError, match="'theta_dot'"):
        identify(RIG, record_from({"torque": np.ones(N), "eps1": np.zeros(N)}), method="sweep")
    with pytest.raises(InputError, match="sampling.rate"):
        identify(RIG, record_from({"eps1": np.zeros(N)}, h=2e-3))
    with pytest.raises(InputError, match="at least 512 samples"):
        identify(RIG, rec.slice(0, 100))


def test_result_is_strict_json_with_the_documented_sections(free_records):
    res = identify(RIG, free_records[0.005, 2])
    text = json.dumps(res, allow_nan=False)  # no NaN/inf anywhere: nulls instead
    back = json.loads(text)
    assert {"rig", "rig_digest", "method", "method_reason", "free", "comparison", "corrections", "warnings",
            "record"} <= set(back)
    fr = back["free"]
    sp = fr["spectrum"]
    assert len(sp["f_hz"]) == len(sp["channels"]["eps1"]) <= 1600
    assert set(sp["noise_floor_db"]) == {"eps1", "eps2", "eps3"}
    for m in fr["modes"]:
        assert {"f_hz", "f_sd_hz", "zeta", "zeta_half_power", "zeta_log_decrement", "f_peak_hz", "decay",
                "channels"} <= set(m)
        assert len(m["decay"]["t_s"]) == len(m["decay"]["amplitude"]) == len(m["decay"]["fit"])


def test_cli_json_text_and_exit_codes(tmp_path, capsys, free_records):
    data = tmp_path / "free.csv"
    free_records[0.01, 2].write_csv(data)
    assert main(["identify", "--rig", "flexarm-default", "--data", str(data), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "free" and len(out["free"]["modes"]) == 2
    assert main(["identify", "--rig", "flexarm-default", "--data", str(data)]) == 0
    text = capsys.readouterr().out
    assert "hub free" in text and "the rig file explains the measurements" in text
    assert main(["identify", "--rig", "flexarm-default", "--data", str(tmp_path / "missing.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["identify", "--rig", "flexarm-default", "--data", str(data), "--write-rig",
                 str(tmp_path / "x.toml")]) == 2  # nothing proposed, nothing written
    assert "no correction proposed" in capsys.readouterr().err and not (tmp_path / "x.toml").exists()


def test_cli_writes_the_corrected_rig(tmp_path, capsys):
    from idhelp import doublet
    from plant.rig import with_values
    from plant.simulate import simulate

    rec = simulate(with_values(RIG, {"tip.mass": 0.13}), doublet(), 20.0, ["modal_damping:ratio=0.01"], seed=10)
    data, out = tmp_path / "tip.csv", tmp_path / "corrected.toml"
    rec.write_csv(data)
    assert main(["identify", "--rig", "flexarm-default", "--data", str(data), "--write-rig", str(out)]) == 0
    assert "proposed: tip.mass" in capsys.readouterr().out
    assert load_rig(out).tip.mass == pytest.approx(0.13, rel=0.03)


def test_sweep_and_ramp_results_are_strict_json(ramp_record):
    from plant.excitation import excitation
    from plant.simulate import simulate

    rec = simulate(RIG, excitation(RIG, "prbs", 20.0, amplitude=0.25, seed=4, hold=0.002), 20.0,
                   ["modal_damping:ratio=0.01"], seed=12)
    for r in (rec, ramp_record):
        res = identify(RIG, r)
        back = json.loads(json.dumps(res, allow_nan=False))
        sec = back[back["method"]]
        if back["method"] == "sweep":
            fr = sec["frf"]
            n = len(fr["f_hz"])
            assert all(len(v) == n for ch in fr["channels"].values() for k, v in ch.items() if k != "unit")
            assert all({"re", "im", "f_hz", "zeta", "label"} <= set(p) for p in sec["fit"]["poles"])
        else:
            fp = sec["friction_plot"]
            assert len(fp["velocity"]) == len(fp["torque"]) and len(fp["model_velocity"]) == len(fp["model_torque"])
