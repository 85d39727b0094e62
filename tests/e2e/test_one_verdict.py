"""One verdict on the page (issue 16): no two panels of the analysis page disagree, on records of the
verdict's contract corpus (``tests/analysis/verdict_corpus.py``).

Each record is imported and analysed; the page is read twice: with the nominal model shown (the
server's judgement of that choice) and with "Switch on what the analysis found" (the analysis's own
judgement, which the JSON gives). Each time the headline or the "your model" line, the failure
shading of the curves, the free-run shading, the residual panel, the "something is missing" text and
the analysis's ladder must tell one story, and that story is the JSON's. The switch must carry the
verdict's joint-fit values, and a card whose effect's value alone differs shows both.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from e2ehelp import OPERATOR, shot
from plant.rig import dumps_rig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
from verdict_corpus import CASES  # noqa: E402 (the record generators of tests/analysis/test_verdict.py)

pytestmark = pytest.mark.browser

# short records, one of each story: nothing missing (empty verdict), a library effect found (the
# switch changes the model), a finer beam the library cannot explain, and a slow friction the free run
# finds (its joint fit differs from its value alone: the cards show both)
RECORDS = ("clean-closed-loop", "coulomb", "finer-beam", "slow-viscous-heavy-arm")
ANALYSIS_MS = 240_000

READ = """() => {
  const a = window.armlab.analysis;
  const num = (sel) => [...document.querySelectorAll(sel)].map((e) => Number(e.dataset.failures));
  const el = (id) => document.getElementById(id);
  return {
    headline: el('verdict-state') && { explained: el('verdict-state').dataset.explained,
      reasons: el('verdict-state').dataset.reasons, text: el('verdict-state').textContent },
    model: { explained: el('model-verdict').dataset.explained, reasons: el('model-verdict').dataset.reasons,
      text: el('model-verdict').textContent },
    unexplained: el('unexplained') ? el('unexplained').textContent : null,
    curves: num('.analysis-curves .plot'),
    failText: Number(el('failures').dataset.count),
    freeRun: num('[data-plot=free-run]'),
    freeText: Number(el('free-run').dataset.count),
    residualWhite: el('residual-verdict').dataset.white,
    residualText: el('residual-verdict').textContent,
    ladder: el('ladder-found').dataset.explained,
    sent: a.sim.effects,
  };
}"""


def _drawn(page) -> None:
    """Wait until every panel shows the judgement of the latest choice (the page's own counter)."""
    page.wait_for_function("() => { const a = window.armlab.analysis; return a && a.job?.state === 'done' "
                           "&& a.drawn != null && a.drawn === a.seq; }", timeout=ANALYSIS_MS)


def _agree(v: dict, explained: bool, reasons: list[str]) -> None:
    """The panels of one model's judgement against each other and against (explained, reasons)."""
    kstep = sum(v["curves"]) > 0
    free = sum(v["freeRun"]) > 0
    white = v["residualWhite"] == "true"
    assert kstep == (v["failText"] > 0)                       # the text under the curves and their shading
    assert free == (v["freeText"] > 0)                        # the free-run line and its shading
    assert kstep == ("failure_windows" in reasons), v
    assert free == ("free_run" in reasons), v
    assert white == ("residual_pattern" not in reasons and "residual_input" not in reasons), v
    if explained:
        assert not kstep and not free and white and not reasons, v
        assert "does not explain" not in v["model"]["text"] and "Not what noise" not in v["residualText"]
    else:
        assert reasons and "does not explain" in v["model"]["text"], v


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    folder = tmp_path_factory.mktemp("verdict-corpus")
    out = {}
    for name in RECORDS:
        rig, rec = CASES[name]()
        path = folder / f"{name}.csv"
        path.write_text(rec.to_csv_text())
        rig_path = folder / f"{name}.toml"        # the case's own rig (the heavy arm is not a built-in)
        rig_path.write_text(dumps_rig(rig))
        out[name] = (rig_path, path)
    return out


@pytest.mark.parametrize("name", RECORDS)
def test_no_two_panels_disagree(server, page, records, name):
    rig, path = records[name]
    imp = server.ok("POST", "/api/sessions/import", files={
        "measurement": (path.name, path.read_bytes(), "text/csv"), "rig": (rig.name, rig.read_bytes(), "application/toml")})
    page.goto(server.url(f"/#/analysis/{imp['id']}", OPERATOR))
    _drawn(page)
    a = json.loads(page.evaluate("JSON.stringify(window.armlab.analysis.result)"))
    j = a["judgement"]
    assert a["explained"] is j["explained"]

    # the nominal model shown first: its panels tell the server's judgement of that choice
    nominal = page.evaluate(READ)
    shown = json.loads(page.evaluate("JSON.stringify(window.armlab.analysis.snapshot().shown)"))
    assert nominal["model"]["explained"] == str(shown["explained"]).lower()
    assert nominal["model"]["reasons"].split() == shown["reasons"]
    _agree(nominal, shown["explained"], shown["reasons"])

    # the headline is the analysis's judgement, and so are its ladder and its words
    assert nominal["headline"]["explained"] == str(j["explained"]).lower() == nominal["ladder"]
    assert nominal["headline"]["reasons"].split() == j["reasons"]
    assert (nominal["unexplained"] is None) == j["explained"]
    if not j["explained"]:
        assert nominal["unexplained"] == a["unexplained"]["text"]

    # the analysis's model: every panel says what the headline says; the switch applies the joint fit
    # even over a value typed in before
    if a["verdict"]:
        e0 = a["effects"][0]
        p0, x0 = next((k, x) for k, x in e0["params"].items() if isinstance(x, (int, float)))
        page.locator(f"li[data-effect='{e0['effect']}'] details.cand-params summary").click()
        field = page.locator(f"[id='sw-{e0['effect']}-{p0}']")
        field.fill(repr(1.5 * x0))
        field.dispatch_event("change")
        _drawn(page)
        assert page.evaluate("window.armlab.analysis.sim.effects")[0]["params"][p0] == pytest.approx(1.5 * x0)
        page.click("#apply-verdict")
        _drawn(page)
    v = page.evaluate(READ)
    assert v["model"]["explained"] == v["headline"]["explained"] == str(j["explained"]).lower()
    assert v["model"]["reasons"] == v["headline"]["reasons"]
    _agree(v, j["explained"], j["reasons"])
    assert (sum(v["curves"]) > 0) == bool(a["failures"]["final"])
    assert (sum(v["freeRun"]) > 0) == bool(a["failures"]["free_run"])
    assert (v["residualWhite"] == "true") == all(r["white"] and r["independent_of_input"] for r in a["residuals"].values())

    # the switch applied the joint fit; a card whose value alone differs shows both
    joint = {e["effect"]: e["params"] for e in a["effects"]}
    assert {e["effect"]: e["params"] for e in v["sent"]} == joint
    solos = 0
    for c in a["candidates"]:
        solo = page.locator(f"#candidates li[data-effect='{c['effect']}'] .cand-solo, "
                            f"#candidates-other li[data-effect='{c['effect']}'] .cand-solo")
        if "solo_params" in c:
            assert json.loads(solo.get_attribute("data-joint")) == joint[c["effect"]]
            assert json.loads(solo.get_attribute("data-solo")) == c["solo_params"]
            assert "fitted alone" in solo.inner_text()
            solos += 1
        else:
            assert solo.count() == 0
    if name == "slow-viscous-heavy-arm":     # the corpus's case whose joint fit moves the friction (test_verdict)
        assert solos >= 1
    shot(page, f"one-verdict-{name}", full_page=True)
