"""The analysis page in the browser (issue 8): import a record with a hidden effect, analyse it
(progress bar), the top suspect is the hidden effect, its switch re-simulates the model and the
fit rises while the error ladder gains a step, the 3D view draws that model as the ghost, a bad
value is refused in the server's words beside its field; a guided experiment starts from a
suspect and, when it ends, its analysis opens; the live model monitor says when the model is
missing something and analyses the run so far; the mode-shape check plots the thesis's points.

``docs/img/analysis.png`` is ``analysis.png`` from a run of this file.
"""

from __future__ import annotations

import json
import time

import pytest

from e2ehelp import OPERATOR, dismiss_webgl_notice, shot, wait_until

pytestmark = pytest.mark.browser

HIDDEN = "modal_damping"
ANALYSIS_S = 120      # an 8 s record takes 5–15 s on the development VM; the margin is for a loaded CI


@pytest.fixture(scope="module")
def hidden_csv(tmp_path_factory):
    """8 s of pulses on the default arm with structural damping the rig file leaves out."""
    from plant.excitation import excitation
    from plant.rig import load_rig
    from plant.simulate import simulate

    rig = load_rig("flexarm-default")
    rec = simulate(rig, excitation(rig, "pulses", 8.0, seed=4), 8.0, [f"{HIDDEN}:ratio=0.015"], seed=5)
    path = tmp_path_factory.mktemp("records") / "damped-pulses.csv"
    path.write_text(rec.to_csv_text())
    return path


def snapshot(page) -> dict:
    return json.loads(page.evaluate("JSON.stringify(window.armlab.analysis ? window.armlab.analysis.snapshot() : null)") or "null")


def wait_analysed(page, timeout: float = ANALYSIS_S) -> dict:
    def done():
        s = snapshot(page)
        return s if s and s["job"] and s["job"]["state"] in ("done", "failed") and s["fit"] is not None else None
    s = wait_until(done, timeout=timeout, every=0.25, what="the analysis to finish and the model to be drawn")
    assert s["job"]["state"] == "done", page.inner_text("#analysis-error")
    return s


@pytest.fixture(scope="module")
def state():
    return {}


def test_import_analyse_switch_the_hidden_effect_on(server, page, hidden_csv, state):
    # import → analyse
    page.goto(server.url("/#/sessions", OPERATOR))
    page.set_input_files("#imp-csv", str(hidden_csv))
    page.select_option("#imp-rig-name", "flexarm-default")
    page.click(".import button[type=submit]")
    page.click("#import-analyse")
    page.wait_for_url("**/#/analysis/*")
    sid = page.url.split("#/analysis/")[1].split("?")[0]
    state["sid"] = sid

    # the job runs with its progress bar, then the result is shown
    page.wait_for_selector("#analysis-progress progress")
    shot(page, "analysis-running", full_page=False)
    s = wait_analysed(page)
    seen = s["progressSeen"]
    assert any(0 < p < 1 for p in seen), f"no progress shown while running: {seen}"
    assert seen == sorted(seen) and seen[-1] == 1
    assert "job=" in page.url                     # a reload follows the same job

    # the top suspect is the hidden effect, with its explanation and fitted value ± uncertainty
    top = page.locator("#candidates li.candidate").first
    assert top.get_attribute("data-effect") == HIDDEN == s["top"]
    assert "damping" in top.locator(".cand-explanation").inner_text()
    assert "ζ = 0.01" in top.locator(".cand-fitted").inner_text() and "±" in top.locator(".cand-fitted").inner_text()

    # nominal first: one rung, the nominal fit; the curves of every channel with failure windows
    before = float(page.get_attribute("#fit-now", "data-fit"))
    assert page.locator("#ladder li").count() == 1
    assert page.locator(".analysis-curves .plot").count() == 5          # θ, θ̇, ε₁…ε₃
    assert int(page.get_attribute("#failures", "data-count")) > 0       # the nominal model fails somewhere

    # switch it on: the model is re-simulated, the fit rises and the ladder gains a step
    page.click(f"label[for='sw-{HIDDEN}']")
    wait_until(lambda: page.locator("#ladder li").count() == 2 and snapshot(page)["ladder"][1]["fit_percent"] is not None,
               what="the ladder's second rung")
    after = float(page.get_attribute("#fit-now", "data-fit"))
    assert after > before + 10, (before, after)
    rungs = page.locator("#ladder li")
    assert rungs.nth(1).get_attribute("data-step") == HIDDEN
    assert float(rungs.nth(1).get_attribute("data-fit")) == pytest.approx(after, abs=0.01)
    assert "+" in rungs.nth(1).locator(".ladder-delta").inner_text()
    assert page.locator(f"#candidates li[data-effect='{HIDDEN}'].on").count() == 1
    s = snapshot(page)
    assert s["choice"] == [HIDDEN] and s["simMs"] is not None
    print(f"switch on → redrawn in {s['simMs']:.0f} ms; fit {before:.1f} → {after:.1f} %")

    # the 3D view follows the session with that model as its ghost
    wait_until(lambda: (snapshot(page)["ghost"] or {}).get("label") == f"model + {HIDDEN}", what="the ghost of the new model")
    snap = wait_until(lambda: (v := server.view3d())["follow"] and v["follow"]["session"] == sid and v,
                      what="the 3D view to follow the session")
    assert snap["nodes"]["/arm/model"]["visible"] is True

    # a value the server refuses: its words beside the field, the field marked, the model kept
    page.locator(f"li[data-effect='{HIDDEN}'] details.cand-params summary").click()
    field = page.locator(f"#sw-{HIDDEN}-ratio")
    field.fill("-1")
    field.dispatch_event("change")
    err = page.locator(f"#sw-{HIDDEN}-err")
    err.wait_for(state="visible")
    assert "ratio" in err.inner_text() and "-1" in err.inner_text()
    assert field.get_attribute("aria-invalid") == "true"
    assert float(page.get_attribute("#fit-now", "data-fit")) == pytest.approx(after, abs=0.01)
    field.fill("0.015")
    field.dispatch_event("change")
    wait_until(lambda: field.get_attribute("aria-invalid") is None and err.inner_text() == ""
               and abs(snapshot(page)["fit"] - after) < 1.0, what="a good value accepted")

    # the mode-shape check: the thesis's tables against this rig's model
    # (the list comes from its own request: the first one fits the thesis's arms, a few seconds)
    page.wait_for_function("document.querySelectorAll('#modeshape-table option').length === 14", timeout=60000)
    page.select_option("#modeshape-table", index=3)
    page.wait_for_selector("#modeshape-values caption:has-text('B04')")
    assert page.locator("#modeshape-values tbody tr").count() == 3
    # each table beside its own (heavy-hub) thesis arm, point 2 judged in standard errors
    own = page.inner_text(".modeshapes .ownarm")
    assert "its own arm" in page.inner_text("#modeshape-values thead") and "standard errors" in own and "η" in own

    # the picture for the README: the fit, the ladder, the suspects and the curves, the hidden effect on
    dismiss_webgl_notice(page)
    shot(page, "analysis-full")
    page.set_viewport_size({"width": 1440, "height": 1250})
    page.evaluate("document.getElementById('sum-h').closest('section').scrollIntoView()")
    shot(page, "analysis", full_page=False)
    page.set_viewport_size({"width": 1440, "height": 1000})


def test_one_cursor_for_curves_residuals_and_the_3d_ghost(server, page, state):
    """Click a curve: the cursor is on every curve and the residual in time; the arrow key steps it by
    one sample (1/rate); the 3D view is asked to draw the session at that very time, paused; a zoom
    dragged on one curve zooms the free-run curves and the residual's time axis too."""
    sid = state.get("sid")
    if sid is None:
        pytest.skip("needs the imported session of the first test")
    page.goto(server.url(f"/#/analysis/{sid}", OPERATOR))
    wait_until(lambda: (snapshot(page) or {}).get("fit") is not None, timeout=60, what="the stored analysis drawn")
    first = page.locator(".analysis-curves .plot").first
    over = first.locator(".u-over")
    box = over.bounding_box()
    over.click(position={"x": box["width"] * 0.5, "y": 30})
    s = snapshot(page)
    t = s["cursor"]
    assert t is not None and s["playback"]["t"] == pytest.approx(t) and s["playback"]["paused"]
    shown = page.evaluate("""() => [...document.querySelectorAll('.analysis-curves .plot-cursor, [data-plot=residual-time] .plot-cursor')]
        .map((e) => e.hidden ? null : (e.getBoundingClientRect().left - e.parentElement.getBoundingClientRect().left)
            / e.parentElement.getBoundingClientRect().width)""")
    # the same time on every plot: the same fraction of each plot's width (the plots sit in two columns)
    assert len(shown) == 6 and None not in shown and max(shown) - min(shown) < 0.01, shown
    page.keyboard.press("ArrowRight")
    t2 = snapshot(page)["cursor"]
    ts = page.evaluate("Array.from(window.armlab.analysis.sim.series.t)")
    i = min(range(len(ts)), key=lambda k: abs(ts[k] - t))
    assert t2 == pytest.approx(ts[i + 1], abs=1e-9) and ts[i] == pytest.approx(t, abs=1e-9)   # the next sample
    fol = wait_until(lambda: (f := server.view3d()["follow"]) and f["session"] == sid
                     and abs(f["position"] - t2) < 1e-9 and f, what="the 3D view at the cursor's time")
    assert fol["paused"] is True

    over.scroll_into_view_if_needed()
    box = over.bounding_box()                                            # the page may have scrolled
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 0.2 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.3 * box["width"], y)
    page.mouse.move(box["x"] + 0.4 * box["width"], y)
    page.mouse.up()
    zoom = snapshot(page)["zoom"]
    assert zoom is not None
    xs = page.evaluate("""() => [...window.armlab.analysis.link.plots].map((p) => [p.u.scales.x.min, p.u.scales.x.max])""")
    assert len(xs) == 11 and all(x == pytest.approx(zoom) for x in xs)    # 5 curves, 5 free runs, the residual
    shot(page, "analysis-cursor", full_page=False)


def test_guided_experiment_from_a_suspect(server, page, state):
    sid = state.get("sid")
    if sid is None:
        pytest.skip("needs the imported session of the previous test")
    page.goto(server.url("/#/sessions", OPERATOR))              # its stored analysis, from the list
    page.get_by_role("link", name=f"analyse session {sid[:8]}").click()
    page.wait_for_url(f"**/#/analysis/{sid}")
    btn = page.locator(f"#candidates li[data-effect='{HIDDEN}'] button.guided-start")
    btn.wait_for()
    assert btn.get_attribute("data-programme") == "ring-the-modes"     # the run that exposes damping
    # a quick version on the simulator, with the effect injected so the run has something to show
    page.click(".guided-settings summary")
    page.select_option("#guided-driver", "sim")
    page.fill("#guided-time-scale", "0.3")
    page.fill("#guided-effects", f"{HIDDEN}:ratio=0.015")
    btn.click()

    # it starts and runs: moves are sent and the progress bar advances
    page.wait_for_selector("#guided-state[data-state='running']")
    exps = [e for e in server.ok("GET", "/api/experiments") if e["state"] == "running"]
    assert len(exps) == 1 and exps[0]["driver_options"]["effects"] == [f"{HIDDEN}:ratio=0.015"]
    wait_until(lambda: page.evaluate("Number(document.querySelector('#guided-progress progress').value)") > 0,
               what="the guided run's progress")
    assert btn.is_disabled()                                           # one guided run at a time
    shot(page, "guided-running", full_page=False)

    # 17 s × 0.3 plus its analysis: when it ends the server analyses it, and the page links to that
    link = page.locator(".guided-analysis")
    link.wait_for(timeout=60000)
    link.click()
    page.wait_for_url("**/#/analysis/*?job=*")
    assert sid not in page.url
    s = wait_analysed(page)
    assert s["top"] is not None and page.locator("#candidates li.candidate").count() >= 1


def test_live_monitor_says_when_the_model_misses_something(server, page):
    exp = server.ok("POST", "/api/experiments", json={
        "rig": "flexarm-default", "driver": "sim", "controller": "lqr",
        "driver_options": {"seed": 3, "effects": ["hub_coulomb_friction:torque=0.08"]}})
    page.goto(server.url("/#/live", OPERATOR))
    banner = page.locator("#monitor")
    banner.wait_for()
    theta = 0.4

    def flagged():
        nonlocal theta
        if banner.get_attribute("data-state") == "missing-physics":
            return True
        server.ok("PUT", f"/api/experiments/{exp['id']}/setpoint", json={"theta": theta, "duration": 0.6})
        theta = -theta
        time.sleep(0.6)
        return False
    wait_until(flagged, timeout=60, every=0.05, what="the monitor to flag the injected friction")
    assert "missing something" in banner.inner_text()
    shot(page, "live-monitor", full_page=False)
    page.click("#monitor-analyse")
    page.wait_for_url(f"**/#/analysis/{exp['session_id']}?job=*")
    wait_analysed(page)
