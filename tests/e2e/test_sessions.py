"""Sessions in the browser: the list, a stored session replays (plots fill, position moves, pause
holds it, the timeline seeks, the 3D view follows with the model ghost) and downloads in each
format; two sessions compare aligned on their first step; a bad import is reported by line."""

from __future__ import annotations

import json
import time

import pytest

from e2ehelp import OPERATOR, dismiss_webgl_notice, shot, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def recorded(server):
    """Two recorded arm runs with the same move under different controllers."""
    return {"lqr": server.record("lqr", theta=0.4, duration=0.5, run_s=3.0),
            "pd": server.record("pd", theta=0.4, duration=0.5, run_s=3.0)}


def replay_state(page) -> dict:
    return json.loads(page.evaluate("""(() => { const r = window.armlab.replay;
        return JSON.stringify({pos: r ? r.position : null, paused: r ? r.paused : null,
                               received: r && r.charts ? r.charts.stats()[0].received : 0}); })()"""))


def test_replay_and_download(server, page, recorded):
    sid = recorded["lqr"]
    page.goto(server.url("/#/sessions", OPERATOR))
    row = page.locator(f"tr[data-session='{sid}']")
    row.wait_for()
    assert "lqr" in row.inner_text() and "stopped" in row.inner_text()
    row.get_by_role("link", name="Replay").click()
    page.wait_for_url(f"**/#/replay/{sid}")
    page.select_option("#speed", "0.25")         # the run is 3.6 s long: quarter speed leaves time to look

    # it plays: the plots fill and the position moves on
    s1 = wait_until(lambda: (s := replay_state(page))["received"] > 100 and s, what="replayed samples in the plots")
    time.sleep(0.6)
    s2 = replay_state(page)
    assert s2["pos"] > s1["pos"] + 0.07 and s2["received"] > s1["received"]      # 0.6 s at 0.25×

    # the 3D view follows the replay and shows the model's ghost (the recorded estimator state)
    snap = wait_until(lambda: (v := server.view3d())["follow"] and v["follow"]["session"] == sid and v,
                      what="the 3D view to follow the replay")
    assert snap["sources"]["flexible_arm"].startswith(f"replay of session {sid[:8]}")
    assert snap["nodes"]["/arm/model"]["visible"] is True

    # pause holds the position
    page.click("#play")
    wait_until(lambda: replay_state(page)["paused"], what="paused")
    p1 = replay_state(page)["pos"]
    time.sleep(0.6)
    assert replay_state(page)["pos"] == pytest.approx(p1, abs=1e-6)
    assert server.view3d()["follow"]["paused"] is True

    # scrub the timeline: seek to t = 1.0 s (the move); the plots restart from there
    page.evaluate("""() => { const s = document.getElementById('timeline');
                              s.value = '1.0'; s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); }""")
    wait_until(lambda: abs(replay_state(page)["pos"] - 1.0) < 0.05, what="the position at 1.0 s after the seek")
    page.click("#play")
    wait_until(lambda: (s := replay_state(page))["received"] > 50 and not s["paused"] and s["pos"] > 1.1,
               what="replay resumed after the seek")
    dismiss_webgl_notice(page)
    shot(page, "replay")

    # downloads: every format arrives as a file
    with page.expect_download() as dl:
        page.click("#replay-h ~ div button[data-format=csv]")
    text = open(dl.value.path()).read()
    assert dl.value.suggested_filename.endswith(".csv")
    assert text.startswith(f"# session: {sid}") and "\nt,torque,theta," in text
    with page.expect_download() as dl:
        page.click("#replay-h ~ div button[data-format=parquet]")
    assert open(dl.value.path(), "rb").read(4) == b"PAR1"
    with page.expect_download() as dl:
        page.click("#replay-h ~ div button[data-format=mat]")
    assert b"MATLAB 5.0" in open(dl.value.path(), "rb").read(128)
    with page.expect_download() as dl:
        page.click("#replay-h ~ div button[data-format=toml]")
    assert 'name = "flexarm-default"' in open(dl.value.path()).read()

    page.goto(server.url("/#/live", OPERATOR))     # leaving the replay hands the 3D view back to live
    wait_until(lambda: server.view3d()["follow"] is None, what="the follow to be released")


def test_compare_two_sessions(server, page, recorded):
    a, b = recorded["lqr"], recorded["pd"]
    page.goto(server.url("/#/sessions", OPERATOR))
    for sid in (a, b):
        page.locator(f"tr[data-session='{sid}'] input[type=checkbox]").check()
    page.click("#compare")
    page.wait_for_url(f"**/#/compare/{a}/{b}")
    page.wait_for_selector("#metrics-table")
    assert page.locator(".charts .plot").count() == 4             # θ, Δθ, tip deflection, Δtip

    def metric(name: str, col: str) -> float:
        return float(page.locator(f"#metrics-table tr[data-metric='{name}'] td[data-session='{col}']").inner_text())

    for col in ("a", "b"):
        rise, settle = metric("rise", col), metric("settling", col)
        assert 0.05 < rise < 1.5 and rise < settle < 4.0
        assert metric("overshoot", col) >= 0
        assert 0 < metric("residual", col) < 5                     # mm RMS of the tip after settling
    assert metric("settling", "a") != metric("settling", "b")      # two controllers, two responses
    # both aligned on their first step: the step event's planned start, from the recorded events
    info = server.ok("GET", f"/api/sessions/{a}")
    step = next(e for e in info["events"] if e["kind"] == "setpoint")
    assert f"at t = {step['payload']['t0']:.3f} s" in page.inner_text("#cmp-h ~ p[role=status]")
    shot(page, "compare")


def test_a_bad_import_is_reported_by_line_and_column(server, page, tmp_path):
    bad = tmp_path / "run.csv"
    bad.write_text("t,torque,theta,theta_dot,eps1,eps2,eps3\n0,0,0,0,0,0,0\n0.001,0,nan,0,0,0,0\n")
    page.goto(server.url("/#/sessions", OPERATOR))
    page.set_input_files("#imp-csv", str(bad))
    page.select_option("#imp-rig-name", "flexarm-default")
    page.click(".import button[type=submit]")
    page.wait_for_selector("#import-error:not(:empty)")
    msg = page.inner_text("#import-error")
    assert "run.csv" in msg and "line 3" in msg and "theta" in msg
