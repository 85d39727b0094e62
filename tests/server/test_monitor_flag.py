"""The live monitor's flag with hysteresis (issue 16): raised after a sustained excess, cleared only with
a margin, so a run on the edge neither flickers nor says "all well" while most windows exceed.

References: ``update_flag`` against an independent formulation of the same rule (look back over the
last k windows instead of counting streaks) on random sequences, and hand-worked sequences; the
monitor's real window statistics fed with synthetic whitened innovations whose normalised innovation
squared is known (E[zᵀz]/n_y = s² for z ~ N(0, s² I))."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from server.monitor import STEP_S, WINDOW_S, FlagState, Hysteresis, ModelMonitor, update_flag


def run(ratios, whites=None, h=Hysteresis()):
    st, out = FlagState(), []
    for i, r in enumerate(ratios):
        st = update_flag(st, r, 0.0 if whites is None else whites[i], h)
        out.append(st.flagged)
    return out


def reference(ratios, whites, h):
    """The rule as look-backs: up once the last raise_after windows were all in excess, down once the
    last clear_after windows were all clear (below the margin)."""
    exc = [r > h.raise_ratio or w > h.raise_white for r, w in zip(ratios, whites)]
    clr = [r < h.clear_ratio and w < h.clear_white for r, w in zip(ratios, whites)]
    f, out = False, []
    for i in range(len(ratios)):
        if not f and i + 1 >= h.raise_after and all(exc[i + 1 - h.raise_after:i + 1]):
            f = True
        elif f and i + 1 >= h.clear_after and all(clr[i + 1 - h.clear_after:i + 1]):
            f = False
        out.append(f)
    return out


def test_matches_the_lookback_formulation_on_random_sequences():
    rng = np.random.default_rng(16)
    h = Hysteresis()
    for _ in range(200):
        n = int(rng.integers(1, 80))
        ratios = rng.choice([0.8, 1.5, 2.5, 3.5, 9.0], size=n).tolist()       # clear, clear, between, excess, excess
        whites = rng.choice([0.01, 0.1, 0.2, 0.4], size=n, p=[0.5, 0.2, 0.2, 0.1]).tolist()
        assert run(ratios, whites, h) == reference(ratios, whites, h)


def test_the_issue_pattern_no_longer_flickers():
    # three windows far above the noise, one below, again and again (the run that flickered every 1–2 s)
    ratios = [9.0, 9.0, 9.0, 1.0] * 12
    flags = run(ratios)
    assert flags[:2] == [False, False] and all(flags[2:])                     # raised once, kept
    old = []                                                                  # the old rule: 3 in a row, any good window clears
    streak = 0
    for r in ratios:
        streak = streak + 1 if r > 3.0 else 0
        old.append(streak >= 3)
    assert sum(a != b for a, b in zip(old, old[1:])) > 10                     # it did flicker
    assert sum(a != b for a, b in zip(flags, flags[1:])) == 1


def test_clears_only_with_a_margin_and_after_a_sustained_quiet():
    h = Hysteresis()
    up = [9.0] * h.raise_after
    assert run(up + [2.5] * 30)[-1] is True                                   # between the thresholds: holds
    quiet = run(up + [1.0] * h.clear_after)
    assert quiet[-2] is True and quiet[-1] is False                           # exactly clear_after clear windows
    broken = run(up + [1.0] * (h.clear_after - 1) + [2.5] + [1.0] * (h.clear_after - 1))
    assert broken[-1] is True                                                 # a window above the margin restarts the count
    assert run([9.0, 9.0, 1.0, 9.0, 9.0])[-1] is False                        # not sustained: never raised
    assert run([1.0, 1.0, 1.0], whites=[0.5, 0.5, 0.5])[-1] is True           # correlated in time counts as excess


def test_bad_thresholds_are_refused_in_words():
    with pytest.raises(ValueError, match="clear_ratio = 4"):
        Hysteresis(clear_ratio=4.0)
    with pytest.raises(ValueError, match="clear_after = 0"):
        Hysteresis(clear_after=0)


@pytest.fixture
def monitor():
    from plant.rig import load_rig

    return ModelMonitor(SimpleNamespace(rig=load_rig("flexarm-default"), session_id="s"))


def feed(mon, seconds, scale, rng):
    n = int(round(seconds / mon.h))
    mon._push(scale * rng.standard_normal((n, len(mon.names))))


def test_the_monitor_on_windows_of_known_statistics(monitor):
    rng = np.random.default_rng(3)
    mon = monitor
    feed(mon, 6.0, 1.0, rng)                                 # sensor noise alone: NIS ratio ≈ 1
    assert mon.state == "watching" and mon.flagged == 0 and mon.checked >= 6.0 / STEP_S - WINDOW_S / STEP_S
    feed(mon, 6.0, 3.0, rng)                                 # 3× the noise: ratio ≈ 9
    assert mon.state == "missing-physics" and mon.view()["flag"]["flagged"] is True
    assert "missing something" in mon.view()["message"]
    # back to noise: the window (2 s) must empty of the excess, then 3 s clear before the flag drops
    states = []
    for _ in range(16):
        feed(mon, STEP_S, 1.0, rng)
        states.append(mon.state)
    first_clear = states.index("watching")
    assert all(s == "missing-physics" for s in states[:first_clear]) and all(s == "watching" for s in states[first_clear:])
    assert first_clear * STEP_S >= Hysteresis().clear_after * STEP_S
    v = mon.view()
    # never "all well" beside a count that says otherwise
    assert "explains the measurements" not in v["message"] and "exceeded" in v["message"]
    assert v["windows_flagged"] > 0 and v["flag"]["was_flagged"] is True
