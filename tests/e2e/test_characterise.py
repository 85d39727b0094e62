"""The characterise page in the browser (issue 9): a free vibration run on the simulator through the
page's guided procedure (a PD step, then the release) and identified — the spectrum and the default
rig's hub-free frequencies (9.423, 25.145 Hz) appear; a refused step and a refused time range show the
server's words beside the field; an imported free vibration (plant.simulate) against a wrong rig file
gets a tip-mass correction that is accepted into a new rig version, shown as a diff and in the version
list, while the session keeps the version it ran with; an imported PRBS shows the Bode plot with
coherence."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from e2ehelp import ARTIFACTS, REPO, shot, wait_until

pytestmark = pytest.mark.browser

F_MODEL = (9.4232, 25.1454)         # hub-free frequencies of the default rig (its default structure, 2 pinned-free
                                    # modes, is the continuum's: physics-notes §2), Hz
ZETA_TRUE = (0.01, 0.01)            # the released arm's damping with modal_damping:ratio=0.01: the ratio itself


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """Simulated measurements (plant.simulate) and a rig file whose tip mass is wrong."""
    from plant.excitation import excitation
    from plant.rig import load_rig
    from plant.simulate import simulate

    d = tmp_path_factory.mktemp("characterise")
    rig = load_rig("flexarm-default")
    u = np.zeros(8000)
    u[:200] = 0.5                                     # 0.5 N m for 0.2 s, then zero torque: a release
    simulate(rig, u, 8.0, ["modal_damping:ratio=0.01"], seed=1).write_csv(d / "free.csv")
    prbs = excitation(rig, "prbs", 20.0, amplitude=0.25, hold=0.002, seed=2)
    simulate(rig, prbs, 20.0, ["modal_damping:ratio=0.01"], seed=1).write_csv(d / "prbs.csv")
    text = (REPO / "rigs" / "flexarm-default.toml").read_text()
    text = text.replace('name = "flexarm-default"', 'name = "flexarm-lab"')
    text = re.sub(r"(?m)^mass = 0\.1 ", "mass = 0.08", text)
    assert 'name = "flexarm-lab"' in text and "mass = 0.08" in text
    (d / "flexarm-lab.toml").write_text(text)
    return d


def result(page) -> dict:
    return json.loads(page.evaluate("JSON.stringify(window.armlab.characterise.lastResult)"))


def results_and_rig_file(page, name: str) -> None:
    """A screenshot of the results and the rig-file panels (what the page found and what it proposes)."""
    top = page.locator("section[aria-labelledby='cz-res-h']").bounding_box()
    bottom = page.locator("section[aria-labelledby='cz-rigfile-h']").bounding_box()
    scroll = page.evaluate("window.scrollY")
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True,
                    clip={"x": 0, "y": top["y"] + scroll - 8, "width": page.viewport_size["width"],
                          "height": bottom["y"] + bottom["height"] - top["y"] + 16})


def open_page(server, page):
    page.goto(server.url("/#/characterise"))
    page.locator("#cz-rig option[value='flexarm-default']").wait_for(state="attached")
    page.locator("#thesis-points").wait_for()          # the thesis's tables have loaded


def refused_run(server, page, field: str, value: str, words: str) -> str:
    """Type a value the server refuses into the card, run: its words appear beside the form and
    nothing is left running. Returns the message."""
    page.fill(f"#cz-{field}", value)
    page.click("#cz-run")
    err = page.locator("#cz-run-error")
    wait_until(lambda: words in err.inner_text(), what=f"the refused {field} in words")
    wait_until(lambda: not [e for e in server.ok("GET", "/api/experiments") if e["state"] in ("starting", "running")],
               what="the refused run's experiment stopped")
    return err.inner_text()


def test_free_vibration_run_on_the_simulator(server, page):
    open_page(server, page)
    # the thesis's 25-trial tables: mean and spread per point beside the model
    rows = page.locator("#thesis-points tbody tr")
    assert rows.count() == 3 and "B01" in page.locator("#thesis-table").input_value() + page.inner_text("#cz-thesis")

    # a refused step is reported beside the field the server names; nothing is left running
    page.fill("#cz-effects", "modal_damping:ratio=0.01")
    assert "theta = 10" in refused_run(server, page, "theta", "10", "outside the hub-angle limits")
    assert page.get_attribute("#cz-theta", "aria-invalid") == "true"

    # the guided free vibration: step, release (zero torque), record, identify
    page.fill("#cz-theta", "0.3")
    page.fill("#cz-record_s", "4")
    page.click("#cz-run")
    page.locator(".idresult[data-method='free']").wait_for(timeout=45000)
    res = result(page)
    assert res["method"] == "free" and res["free"]["hub"] == "free"
    modes = res["free"]["modes"]
    f = [m["f_hz"] for m in modes]
    # each judged by its own reported uncertainty as well as a fixed tolerance: where the release catches the
    # second mode's swing (the browser's timing, which load shifts) sets its amplitude, and with it how well
    # 0.4 s of a 4 %-damped 25 Hz mode pins its frequency (f_sd 0.17 Hz seen). Mode 1 is always there;
    # mode 2 may be too weak to report at an unlucky phase, never reported wrong.
    assert 1 <= len(modes) <= 2, f
    for m, f_true, z_true in zip(modes, F_MODEL, ZETA_TRUE):
        assert abs(m["f_hz"] - f_true) <= max(5e-3 * f_true, 3 * m["f_sd_hz"]), m
        assert abs(m["zeta"] - z_true) <= max(0.15 * z_true, 3 * m["zeta_sd"]), m

    # the spectrum with its peaks, the modes table, the mode shapes against the model
    peaks = json.loads(page.get_attribute(".xyplot[data-peaks]", "data-peaks"))
    assert peaks == pytest.approx(f)
    table = page.inner_text("#modes-table")
    # the model column (5 significant digits) shows the default rig's pinned-free frequencies;
    # 25.7 was the second mode of the former clamped-free default (25.72 Hz)
    assert f"\t{F_MODEL[0]:.4f}\t" in table and f"\t{F_MODEL[1]:.3f}\t" in table
    # the spectrum, a decay line per mode that has one, a shape per mode: drawn one after another, so a loaded machine may still be drawing
    plots = 1 + sum(1 for m in modes if m.get("decay", {}).get("t_s")) + len(res["free"]["shapes"])
    wait_until(lambda: page.locator(".idresult canvas").count() >= plots, timeout=30,
               what=f"the {plots} plots of the result")
    assert all(s["mac"] > 0.95 for s in res["free"]["shapes"])
    assert "explains the measurements" in page.inner_text("#corrections-note")
    sess = server.ok("GET", f"/api/sessions/{res['session_id']}")
    assert sess["kind"] == "live" and sess["controller"] == "pd"
    shot(page, "characterise-run")

    # a time range with no samples: the server's words beside the form, the field marked
    page.fill("#cz-t0", "100")
    page.click("#cz-identify")
    id_err = page.locator("#cz-id-error")
    wait_until(lambda: "no samples in the chosen time range" in id_err.inner_text(), what="the refused range in words")
    assert page.get_attribute("#cz-t0", "aria-invalid") == "true"


def test_import_then_accept_a_correction(server, page, records):
    open_page(server, page)
    page.set_input_files("#cz-csv", str(records / "free.csv"))
    page.set_input_files("#cz-rigfile", str(records / "flexarm-lab.toml"))
    page.click("#cz-import-btn")
    page.locator(".idresult[data-method='free']").wait_for(timeout=30000)
    res = result(page)
    assert res["rig"] == "flexarm-lab" and res["method"] == "free"
    f = [m["f_hz"] for m in res["free"]["modes"]]
    assert f[0] == pytest.approx(F_MODEL[0], rel=5e-3) and f[1] == pytest.approx(F_MODEL[1], rel=5e-3)
    assert page.get_attribute(".xyplot[data-peaks]", "data-peaks")

    # a key the rig file has not got: refused in the server's words, the key field marked
    page.fill("#own-key", "tip.mas")
    page.fill("#own-value", "0.1")
    page.click("#own-accept")
    wait_until(lambda: "is not a key of this rig file" in page.inner_text("#own-error"), what="the refused key in words")
    assert page.get_attribute("#own-key", "aria-invalid") == "true"

    # the tip-mass proposal (the file says 0.08 kg; the arm has 0.10 kg) is accepted into a new version
    props = res["corrections"]["proposals"]
    i = next(k for k, p in enumerate(props) if list(p["updates"]) == ["tip.mass"])
    assert props[i]["updates"]["tip.mass"] == pytest.approx(0.10, rel=0.05)
    page.click(f"button.accept[data-proposal='{i}']")
    diff = page.locator("#rig-diff")
    diff.wait_for()
    assert "-mass = 0.08" in diff.inner_text() and re.search(r"\+mass = 0\.09|\+mass = 0\.1", diff.inner_text())
    vers = server.ok("GET", "/api/rig-versions/flexarm-lab")
    new = vers["current"]
    row = page.locator(f"#versions-table tr[data-digest='{new}']")
    row.wait_for()
    assert "current" in row.inner_text() and "tip.mass" in row.inner_text()
    assert len(vers["versions"]) == 2                     # the base the session ran with, and the new one
    # the session still names the version it ran with
    assert server.ok("GET", f"/api/sessions/{res['session_id']}")["rig_digest"] == res["session_rig_digest"] != new
    shot(page, "characterise-accepted")
    results_and_rig_file(page, "characterise")          # docs/img/characterise.png is this one


def test_imported_sweep_shows_the_bode_plot(server, page, records):
    open_page(server, page)
    page.locator("label[for='cz-kind-sweep']").click()
    page.set_input_files("#cz-csv", str(records / "prbs.csv"))
    page.click("#cz-import-btn")
    page.locator(".idresult[data-method='sweep'] .bode").wait_for(timeout=30000)
    res = result(page)
    assert res["sweep"]["fit"]["structure"] == "arm"
    assert page.locator(".bode .xyplot").count() == 3           # magnitude, phase, coherence
    assert "mode 1, hub free" in page.inner_text("#poles-table")
    free = [m["f_free_hz"] for m in res["sweep"]["fit"]["arm"]["modes"]]
    assert free[0] == pytest.approx(F_MODEL[0], rel=0.01)
    page.select_option("#bode-channel", "eps1")
    wait_until(lambda: page.get_attribute(".bode", "data-channel") == "eps1", what="the strain's Bode plot")
    shot(page, "characterise-bode")


def test_sweep_run_on_the_simulator(server, page):
    """The open-loop controller plays a PRBS on the torque; the session is identified as a sweep."""
    open_page(server, page)
    page.locator("label[for='cz-kind-sweep']").click()
    assert page.is_hidden("#cz-f0") and page.is_visible("#cz-hold")      # PRBS: a bit time, no chirp band
    # ζ = 3 %: a 10 s sweep's 0.49 Hz lines resolve mode 1's 0.57 Hz half-power band; at 1 % (0.19 Hz) a
    # record this short cannot (docs/identify.md: the sweep's resolution)
    page.fill("#cz-effects", "modal_damping:ratio=0.03")
    # a refused programme: the server names the field, nothing is left running
    assert "gains.amplitude = 50" in refused_run(server, page, "amplitude", "50", "peak torque")

    page.fill("#cz-amplitude", "0.25")
    page.fill("#cz-duration", "10")
    page.click("#cz-run")
    page.locator(".idresult[data-method='sweep'] .bode").wait_for(timeout=60000)
    res = result(page)
    assert res["method"] == "sweep" and res["sweep"]["fit"]["structure"] == "arm", json.dumps(
        {k: v for k, v in res["sweep"]["fit"].items() if k not in ("frf",)}, default=str)[:3000]
    free = [m["f_free_hz"] for m in res["sweep"]["fit"]["arm"]["modes"]]
    assert free[0] == pytest.approx(F_MODEL[0], rel=5e-3) and free[1] == pytest.approx(F_MODEL[1], rel=5e-3)
    sess = server.ok("GET", f"/api/sessions/{res['session_id']}")
    assert sess["controller"] == "open-loop" and sess["duration"] >= 10


def test_escape_stops_a_procedure(server, page):
    """Esc (the E-stop) during a guided run stops the rig, and the procedure says it stopped."""
    open_page(server, page)
    page.fill("#cz-record_s", "20")
    page.click("#cz-run")
    wait_until(lambda: [e for e in server.ok("GET", "/api/experiments") if e["state"] == "running"],
               what="the procedure's experiment running")
    page.keyboard.press("Escape")
    wait_until(lambda: "E-stop" in page.inner_text("#cz-run-state"), what="the procedure stopped by the E-stop")
    exps = server.ok("GET", "/api/experiments")
    assert not [e for e in exps if e["state"] == "running"]
    assert any(e["end_reason"] == "estop" for e in exps)
    assert not page.is_disabled("#cz-run")
