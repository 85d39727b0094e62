"""``armlab sessions list|export|import`` in-process, on both backends."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from armlab.cli import main
from plant.measurement import parse_csv, read_csv
from plant.simulate import simulate
from sessions.store import SessionStore
from sessiondata import ARM, ticks, write_session


@pytest.fixture
def argv(backend):
    url, data_dir = backend
    return ["sessions", "--data-dir", str(data_dir)] + (["--database-url", url] if url else [])


def test_import_list_export(argv, backend, tmp_path, capsys):
    csv = tmp_path / "run.csv"
    simulate(ARM, np.full(500, 0.1), 0.5, seed=2).write_csv(csv)
    assert main(argv + ["import", "--rig", "flexarm-default", "--data", str(csv), "--user", "ann"]) == 0
    sid = capsys.readouterr().out.strip()
    assert len(sid) == 32
    assert main(argv + ["list", "--json", "--kind", "imported"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed["total"] == 1 and listed["items"][0]["id"] == sid and listed["items"][0]["user"] == "ann"
    assert main(argv + ["list"]) == 0
    table = capsys.readouterr().out
    assert sid in table and "imported" in table and "1 of 1" in table
    out = tmp_path / "back.csv"
    assert main(argv + ["export", sid[:8], "--out", str(out)]) == 0     # a unique prefix is enough
    assert np.array_equal(read_csv(out)["theta"], read_csv(csv)["theta"])
    mat = tmp_path / "back.mat"
    assert main(argv + ["export", sid, "--format", "mat", "--out", str(mat)]) == 0
    assert scipy.io.loadmat(mat)["theta"].shape == (500, 1)


def test_export_to_stdout_and_suggested_name(argv, backend, tmp_path, capsys, monkeypatch):
    store = SessionStore.from_url(*backend)
    sid = write_session(store, ticks("flexible_arm", 0.2))
    store.close()
    assert main(argv + ["export", sid, "--format", "csv", "--out", "-"]) == 0
    assert parse_csv(capsys.readouterr().out).n == 200
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["export", sid, "--format", "toml"]) == 0
    name = capsys.readouterr().err.strip()
    assert name.endswith(".toml") and (tmp_path / name).read_text().startswith("[rig]")


def test_errors_are_one_line_and_exit_2(argv, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,torque,theta,theta_dot,eps1,eps2,eps3\n0,0,0,0,0,0,0\n0.001,0,nan,0,0,0,0\n")
    assert main(argv + ["import", "--rig", "flexarm-default", "--data", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "'theta'" in err and "not a finite number" in err
    assert main(argv + ["import", "--rig", "flexarm-default", "--data", str(tmp_path / "missing.csv")]) == 2
    assert "cannot be read" in capsys.readouterr().err
    assert main(argv + ["export", "f" * 32]) == 2
    assert "no session" in capsys.readouterr().err
    assert main(argv + ["list", "--since", "yesterday"]) == 2
    assert "not an ISO 8601" in capsys.readouterr().err
    assert main(argv + ["list", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["total"] == 0      # nothing half-imported
