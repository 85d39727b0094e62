"""Writing one's own effect on the analysis page (issue 15, spec §3.1–§3.2), in Chromium.

A record with quadratic air drag on the hub (a user term, c = 0.006 N m s²/rad², outside the
library) is analysed: not explained, the page shows what is left and the suggested terms. The user
types an effect into the editor; a bad name is refused live, in the parser's words, with the field
and the token marked; the corrected effect is fitted on the session like a library effect: it joins
the suspects, the ladder and the 3D ghost, the error falls to the noise floor and the fitted c is the truth. A
viewer sees the "save" control disabled with the reason; the operator saves it into a new version
of the rig, which holds the effect at its fitted value.

The record's rig is the default arm under its own name (``flexarm-drag``), so the version saved
here changes no rig that the other browser tests analyse.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from e2ehelp import OPERATOR, VIEWER, shot

pytestmark = pytest.mark.browser

TRUE_C = 0.006
RIG_NAME = "flexarm-drag"
ANALYSIS_MS = 240_000   # 12 s at 1 kHz: ~11 s alone on the development VM, minutes on a loaded CI
EXPRESSION = "-c*abs(theta_dot)*theta_dot"


def _pd(k, t, y):
    ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -5.08, 5.08))


@pytest.fixture(scope="module")
def drag_session(server):
    from plant.effects import register_user
    from plant.effects.user import load_effects
    from plant.rig import dumps_rig, load_rig
    from plant.simulate import simulate

    rig = replace(load_rig("flexarm-default"), name=RIG_NAME)
    register_user(load_effects('[effect.truth]\nenters = "hub_torque"\nexpression = "-c*abs(theta_dot)*theta_dot"\n'
                               'params = { c = 0.0 }\nbounds = { c = [0.0, 1.0] }\n'))
    rec = simulate(rig, _pd, 12.0, [f"user:truth:c={TRUE_C}"], seed=3)
    out = server.ok("POST", "/api/sessions/import", files={
        "measurement": ("drag.csv", rec.to_csv_text()), "rig": ("flexarm-drag.toml", dumps_rig(rig))})
    return out["id"]


def result(page) -> dict:
    return json.loads(page.evaluate("JSON.stringify(window.armlab.analysis?.result ?? null)") or "null")


def wait_result(page, with_effect: str | None = None) -> dict:
    """Wait until the page shows a finished job's result (holding ``with_effect`` among its user effects)."""
    page.wait_for_function(
        """(id) => { const a = window.armlab.analysis; const j = a && a.job;
                     return j && (j.state === 'failed' || (j.state === 'done' && a.result && a.sim
                       && (!id || (a.result.user_effects?.ids ?? []).includes(id)))); }""",
        arg=with_effect, timeout=ANALYSIS_MS)
    assert page.evaluate("window.armlab.analysis.job.state") == "done", page.inner_text("#analysis-error")
    return result(page)


def wait_state(page, state: str) -> None:
    page.wait_for_selector(f"#user-effect[data-state={state}]")


def test_write_fit_and_save_a_user_effect(server, page, drag_session, browser_context):
    sid = drag_session
    page.goto(server.url(f"/#/analysis/{sid}", OPERATOR))
    r = wait_result(page)
    # the library alone does not explain air drag; the page says what is left and suggests terms
    assert r["explained"] is False
    remaining = page.inner_text("#ue-remaining")
    assert f"{round(100 * r['unexplained']['remaining'])} %" in remaining
    terms = r["unexplained"]["terms"]
    if terms:
        assert page.locator("#ue-terms li").count() == len(terms)
        assert page.locator("#ue-terms li").first.get_attribute("data-expression") == terms[0]["expression"]
        # a suggested term fills the editor, ready to fit: c·(form), c from the term search
        page.click("#ue-terms li .ue-use-term")
        assert page.input_value("#ue-expression") == f"c * ({terms[0]['expression']})"
        assert page.input_value("#ue-enters") == terms[0]["enters"]
        assert float(page.input_value("#ue-p0-value")) == pytest.approx(terms[0]["coefficient"])
        wait_state(page, "valid")

    # type an effect; a name the grammar lacks is refused while typing, naming the token
    page.fill("#ue-name", "drag")
    page.fill("#ue-physics", "air drag on the beam")
    page.select_option("#ue-enters", "hub_torque")
    page.fill("#ue-p0-value", "0.001")
    page.fill("#ue-p0-lo", "0")
    page.fill("#ue-p0-hi", "0.1")
    page.fill("#ue-expression", "-c*abs(omega)*theta_dot")
    wait_state(page, "invalid")
    assert "'omega'" in page.inner_text("#ue-error") and "column 8" in page.inner_text("#ue-error")
    assert page.get_attribute("#ue-expression", "aria-invalid") == "true"
    assert page.inner_text("#ue-token") == "omega"
    assert page.is_disabled("#ue-fit")
    # a bound that does not hold the start value: the parameter's field is marked
    page.fill("#ue-expression", EXPRESSION)
    page.fill("#ue-p0-hi", "0.0005")
    wait_state(page, "invalid")
    assert page.get_attribute("#user-effect", "data-field") == "params.c"
    assert page.get_attribute("#ue-p0-value", "aria-invalid") == "true"
    page.fill("#ue-p0-hi", "0.1")
    wait_state(page, "valid")
    assert page.get_attribute("#ue-expression", "aria-invalid") is None
    assert "user:drag" in page.inner_text("#ue-check")
    assert page.is_disabled("#ue-save")                       # nothing fitted yet: nothing to store
    shot(page, "user-effect-editor", full_page=False)

    # fit: the session is analysed again with the effect, which is fitted like a library effect
    page.click("#ue-fit")
    r = wait_result(page, "user:drag")
    assert r["verdict"] == ["user:drag"] and r["explained"] is True
    c = r["effects"][0]["params"]["c"]
    assert abs(c - TRUE_C) < 0.02 * TRUE_C, c
    assert page.locator('#candidates li[data-effect="user:drag"]').count() == 1
    # the ladder: nominal, then the user effect, which brings the error down to the noise floor
    rungs = page.locator("#ladder-found li")
    assert [rungs.nth(i).get_attribute("data-step") for i in range(rungs.count())] == ["nominal", "user:drag"]
    floor = r["model"]["noise_floor_cost"]
    assert r["ladder"][0]["cost"] > 5 * floor and r["ladder"][-1]["cost"] < 1.1 * floor, r["ladder"]
    assert float(rungs.nth(1).get_attribute("data-fit")) > float(rungs.nth(0).get_attribute("data-fit"))
    assert "user:drag" in page.inner_text("#ue-fitted")
    # switched on, the curves and "your model" follow, through the effect's file
    page.click("#apply-verdict")
    page.wait_for_function("() => { const s = window.armlab.analysis.snapshot(); "
                           "return s.choice.includes('user:drag') && s.ladder.length === 2 && s.ladder[1].fit_percent != null; }")
    snap = json.loads(page.evaluate("JSON.stringify(window.armlab.analysis.snapshot())"))
    assert snap["fit"] == pytest.approx(r["ladder"][-1]["fit_percent"], abs=0.05)
    assert snap["fit"] > snap["baselineFit"]
    # and the 3D view draws that model, the user effect in it, as its ghost
    page.wait_for_function("() => (window.armlab.analysis.snapshot().ghost?.label ?? '') === 'model + user:drag'")

    # a viewer sees the save control disabled, with the reason
    viewer = browser_context.new_page()
    try:
        viewer.goto(server.url(f"/#/analysis/{sid}", VIEWER))
        viewer.wait_for_selector("#ue-fitted")          # the stored result opens with the fitted effect
        assert viewer.input_value("#ue-name") == "drag" and viewer.input_value("#ue-expression") == EXPRESSION
        viewer.wait_for_function("() => document.querySelector('#ue-save').title.includes('operator')")
        assert viewer.is_disabled("#ue-save")
        assert "operator" in viewer.inner_text("#user-effect .role-note")
        assert "operator token" in viewer.inner_text("#ue-save-why")
    finally:
        viewer.close()

    # the operator saves it into a new version of the rig, at its fitted value
    page.wait_for_selector("#ue-save:not([disabled])")
    page.click("#ue-save")
    page.wait_for_selector("#ue-saved[data-digest]")
    digest = page.get_attribute("#ue-saved", "data-digest")
    versions = server.ok("GET", f"/api/rig-versions/{RIG_NAME}")
    assert versions["current"] == digest
    from plant.effects.user import rig_effects
    from plant.rig import loads_rig

    stored = loads_rig(server.ok("GET", f"/api/rig-versions/{RIG_NAME}/{digest}")["toml"])
    (ue,) = rig_effects(stored)
    assert ue.id == "user:drag" and ue.expression == EXPRESSION and ue.params["c"] == pytest.approx(c)
    shot(page, "user-effect-fitted", full_page=False)
