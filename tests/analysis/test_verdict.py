"""One verdict (issue 16): the JSON's panels never contradict each other.

Records from the project's simulator (``plant.simulate``): nothing hidden (closed and open
loop, the SCARA), a library effect, and a slow effect on a long, heavy-tipped arm that the
0.2 s prediction hides (hub viscous friction 0.02 N m s/rad under open-loop torque steps).
The contract (``assert_one_verdict``) is checked on every one of them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from analysis.api import analyze
from analysis.verdict import FAIL_RATIO

sys.path.insert(0, str(Path(__file__).parent))
from verdict_corpus import CASES, SLOW  # noqa: E402 (the record generators, shared with the browser test)

_CACHE: dict = {}


def result(case):
    if case not in _CACHE:
        rig, rec = CASES[case]()
        res = analyze(rig, rec)
        _CACHE[case] = (res, res.to_json())
    return _CACHE[case]


def assert_one_verdict(out: dict) -> None:
    """The contract of issue 16 on one analysis JSON."""
    j = out["judgement"]
    res = out["residuals"]
    clean = (not out["failures"]["final"] and not out["failures"]["free_run"]
             and all(v["white"] and v["independent_of_input"] for v in res.values()))
    assert out["explained"] is j["explained"]
    assert out["explained"] == (clean and not j["reasons"]), j
    if out["explained"]:
        assert "unexplained" not in out and j["free_run"]["within_noise"]
    else:
        u = out["unexplained"]
        assert u["text"] and u["channels"] and u["reasons"] == j["reasons"]
    # the failure windows start after the stated start-up
    assert j["startup"]["reason"]
    for w in out["failures"]["final"] + out["failures"]["free_run"]:
        assert w["t0"] >= j["startup"]["to_s"] - 1e-9 and w["peak_ratio"] > FAIL_RATIO
    # the verdict's effects are the joint fit's, and every panel quotes the joint numbers
    joint = {e["effect"]: e["params"] for e in out["effects"]}
    assert set(out["verdict"]) <= set(joint) and list(joint) == out["verdict"]
    for c in out["candidates"]:
        if c["effect"] in joint:
            assert c["params"] == joint[c["effect"]] and c["params_from"] == "joint fit of the verdict"
        else:
            assert "solo_params" not in c


@pytest.mark.parametrize("case", [c for c in CASES if c not in SLOW]
                         + [pytest.param(c, marks=pytest.mark.slow) for c in SLOW])
def test_every_panel_tells_the_same_verdict(case):
    assert_one_verdict(result(case)[1])


@pytest.mark.parametrize("case", ["clean-closed-loop", "clean-open-prbs",
                                  pytest.param("scara-clean", marks=pytest.mark.slow)])
def test_nothing_hidden_is_explained_with_no_false_effect(case):
    """The simulator's own record: explained, nothing in the verdict, no window flagged (the filter's
    start-up included), every residual white and independent of the input, the free run within the noise."""
    _nothing_hidden(result(case)[1])


@pytest.mark.slow
def test_a_found_payload_on_the_scara_is_explained():
    """A found 1.5 kg SCARA payload: the quill's free run is followed once the payload may move by 1 %."""
    out = result("scara-payload")[1]
    assert out["verdict"] == ["payload"] and out["explained"] is True


def _nothing_hidden(out):
    assert out["verdict"] == [] and out["explained"] is True
    assert out["failures"]["final"] == [] and out["failures"]["free_run"] == []
    assert all(v["white"] and v["independent_of_input"] for v in out["residuals"].values())
    fr = out["judgement"]["free_run"]
    assert max(fr["channels"].values()) < 1.5


def test_a_slow_effect_the_short_prediction_hides_is_never_nothing_missing():
    """Hub viscous friction 0.02 N m s/rad on a 2 m arm with a 2 kg tip, open-loop torque steps: over 0.2 s
    the friction barely changes the rate (b/J ≈ 0.003 /s), so the k-step search took an amplifier lag for it
    and called the record explained; the free run of that model parts by 9× the noise. The free run points to
    the friction, which is then fitted with the verdict and found, near its true value."""
    res, out = result("slow-viscous-heavy-arm")
    lead = out["judgement"]["free_run_lead"]
    assert lead["effect"] == "hub_viscous_friction" and lead["free_run_peak_before"] > FAIL_RATIO
    assert lead["params"]["coefficient"] == pytest.approx(0.02, rel=0.25)
    found = "hub_viscous_friction" in out["verdict"]
    assert found or (out["explained"] is False and "free_run" in out["unexplained"]["reasons"])
    assert found and lead["adopted"] is True
    b = next(e["params"]["coefficient"] for e in out["effects"] if e["effect"] == "hub_viscous_friction")
    assert b == pytest.approx(0.02, rel=0.1)
    assert out["judgement"]["free_run"]["within_noise"]
    # the nominal model's free run, uncorrected, is far outside the noise: what the issue saw
    nominal = res.judgement_of(res.discovery.baseline)
    assert max(nominal.free_run["uncorrected"].values()) > 5.0
    assert not nominal.free_run["within_noise"]
