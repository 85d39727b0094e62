"""User effects and the form of the missing term (issue 15, spec §3.1–3.2) on physics outside the library.

The records are made by the project's simulator with user terms (physics the library lacks); the
analysis must not call them explained with the library alone, must fit the user's effect when given,
and the term search must name the form. A few records only: the randomised run is
``bench/out_of_library.py``.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from analysis.terms import stlsq
from plant.effects import apply_effects, load_plugins, parse_effect, register_user
from plant.effects.user import load_effect_file, load_effects
from plant.rig import load_rig
from plant.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
RIG = load_rig("flexarm-default")
EXAMPLE = ROOT / "examples" / "aero_drag.toml"


def pd(k, t, y):
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))


def test_stlsq_recovers_a_sparse_combination():
    """Against the definition: r = 3 J₂ − 0.5 J₇ + small noise in 12 correlated columns → support {2, 7}."""
    rng = np.random.default_rng(0)
    base = rng.standard_normal((2000, 12))
    J = base + 0.3 * base[:, [0]]             # correlated columns, unequal scales
    scales = np.logspace(-3, 3, 12)
    J *= scales
    true = np.zeros(12)
    true[2], true[7] = 3.0 / scales[2], -0.5 / scales[7]   # contributions of 3 and 0.5 column norms
    r = J @ true + 1e-3 * rng.standard_normal(2000)
    xi = stlsq(J, r, threshold=0.05)
    assert set(np.flatnonzero(xi)) == {2, 7}
    np.testing.assert_allclose(xi[[2, 7]], true[[2, 7]], rtol=1e-3)
    # with the ridge of the analysis the support is the same and the values within the ridge's shrinkage
    xr = stlsq(J, r, threshold=0.05, alpha=0.05)
    assert set(np.flatnonzero(xr)) == {2, 7}
    np.testing.assert_allclose(xr[[2, 7]], true[[2, 7]], rtol=0.1)  # shrinkage about α/(1 + α) ≈ 5 %


def test_plugin_through_the_entry_point_group(tmp_path, monkeypatch):
    """The example plugin, registered by a throw-away dist-info, is found and simulated like a built-in."""
    dist = tmp_path / "armlab_cogging_plugin-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: armlab-cogging-plugin\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text("[armlab.effects]\ncogging = cogging\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(ROOT / "examples" / "armlab_cogging_plugin"))
    importlib.invalidate_caches()
    # the plugin lives only as long as this test: later tests see the built-ins alone
    import plant.effects as registry

    saved = dict(registry.REGISTRY)
    monkeypatch.setattr(registry, "_plugins_loaded", registry._plugins_loaded)
    try:
        _plugin_case()
    finally:
        registry.REGISTRY.clear()
        registry.REGISTRY.update(saved)


def _plugin_case() -> None:
    assert "cogging" in load_plugins(force=True)
    truth = apply_effects(RIG, [parse_effect("cogging:amplitude=0.05,periods=24")])
    assert len(truth.user_terms) == 1
    n = 2000
    U = np.full(n, 0.05)
    a = simulate(RIG, U, n * RIG.sampling.period, [parse_effect("cogging:amplitude=0.05,periods=24")], noise=False)
    b = simulate(RIG, U, n * RIG.sampling.period, [], noise=False)
    # a detent torque ripple of 24 per revolution shows in the rate: it oscillates about the nominal
    d = a["theta_dot"] - b["theta_dot"]
    assert np.max(np.abs(d)) > 1e-3 and np.sum(np.diff(np.sign(d[200:])) != 0) >= 2


@pytest.fixture(scope="module")
def drag_csv(tmp_path_factory):
    register_user(load_effect_file(EXAMPLE))
    path = tmp_path_factory.mktemp("drag") / "drag.csv"
    simulate(RIG, pd, 12.0, ["user:aero_drag:c=0.006"], seed=3).write_csv(path)
    return path


def _analyze_cli(*args) -> dict:
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    import os
    env["NUMBA_CACHE_DIR"] = os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    p = subprocess.run([sys.executable, "-m", "armlab", "analyze", "--rig", "flexarm-default", "--json", *args],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_drag_without_the_user_effect_is_not_explained(drag_csv):
    """Air drag is in no library: the record must not be called explained, and §3.1's object says what is left."""
    out = _analyze_cli("--data", str(drag_csv))
    assert out["explained"] is False
    u = out["unexplained"]
    assert set(u) >= {"text", "remaining", "channels", "terms"} and 0.0 < u["remaining"] <= 1.0
    assert u["channels"] and all(c in out["final"]["channels"] for c in u["channels"])
    for t in u["terms"]:  # never a library effect under another name
        assert t["expression"] not in ("theta_dot", "sign(theta_dot)", "sin(theta)", "cos(theta)")
        assert t["enters"] in ("hub_torque", "delivered_torque", "theta", "theta_dot", "eps1", "eps2", "eps3")
    if u["terms"]:
        assert u["terms"][0]["expression"] == "theta_dot*abs(theta_dot)"
        assert u["terms"][0]["coefficient"] < 0


def test_drag_with_the_user_effect_is_fitted_and_explained(drag_csv):
    out = _analyze_cli("--data", str(drag_csv), "--effects", str(EXAMPLE))
    assert "user:aero_drag" in out["verdict"]
    assert out["verdict"][0] == "user:aero_drag"
    c = next(e for e in out["effects"] if e["effect"] == "user:aero_drag")["params"]["c"]
    assert c == pytest.approx(0.006, rel=0.05)
    assert out["explained"] is True
    assert [s["step"] for s in out["ladder"]][:2] == ["nominal", "user:aero_drag"]
    assert out["ladder"][1]["cost"] < out["ladder"][0]["cost"]
    cand = next(k for k in out["candidates"] if k["effect"] == "user:aero_drag")
    assert cand["significant"] is True and cand["error_reduction"] > 0.3


def test_bad_effect_file_on_the_cli_names_the_token(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent('''
        [effect.x]
        enters = "hub_torque"
        expression = "-c * theta_dot * omega"
        params = { c = 0.001 }
        bounds = { c = [0.0, 1.0] }
    '''))
    p = subprocess.run([sys.executable, "-m", "armlab", "analyze", "--rig", "flexarm-default", "--data", "x.csv",
                        "--effects", str(bad)], capture_output=True, text=True, env={"PYTHONPATH": str(ROOT),
                                                                                      "PATH": "/usr/bin:/bin"})
    assert p.returncode == 2
    assert "'omega'" in p.stderr and "column 18" in p.stderr


def test_user_effect_text_loads_like_a_file():
    ues = load_effects(EXAMPLE.read_text())
    assert [u.id for u in ues] == ["user:aero_drag", "user:gauge2_gain"]


def test_analysis_route_takes_a_user_effect_text(tmp_path):
    """REST side for the dashboard's editor: the request body carries §3.2 text; a bad one is a 422 naming the token."""
    sys.path.insert(0, str(ROOT / "tests" / "server"))
    from fastapi.testclient import TestClient
    from srvhelp import VI, controllers, make_settings

    from server.app import create_app

    app = create_app(make_settings(tmp_path), controllers=controllers())
    bad = '[effect.x]\nenters = "hub_torque"\nexpression = "-c * theta_dot * omega"\n' \
          'params = { c = 0.001 }\nbounds = { c = [0.0, 1.0] }\n'
    with TestClient(app) as c:
        r = c.post("/api/sessions/nosuch/analysis", headers=VI, json={"effects": bad})
        assert r.status_code == 422 and "'omega'" in r.text and "column 18" in r.text
        r = c.post("/api/sessions/nosuch/analysis", headers=VI, json={"effects": EXAMPLE.read_text()})
        assert r.status_code == 404  # the text is fine; the session is not
        assert c.post("/api/sessions/nosuch/analysis", headers=VI).status_code == 404  # no body: as before
