"""The live monitor's flag with hysteresis (issue 16): raised after a sustained excess, cleared only with
a margin, so a run on the edge neither flickers nor says "all well" while most windows exceed; its
window judged with the verdict's rule and noise model.

References: ``update_flag`` against an independent formulation of the same rule (look back over the
last k windows instead of counting streaks) on random sequences, and hand-worked sequences; the
monitor's real window statistics fed with synthetic innovations of known size (s × the noise band:
moving RMS ≈ s bands); records of the simulator fed row by row, the monitor's noise scale against the
analysis's (``analysis.data.prepare``) on the same record."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from server.monitor import STEP_S, WINDOW_S, FlagState, Hysteresis, ModelMonitor, update_flag


def run(ratios, patterns=None, h=Hysteresis()):
    st, out = FlagState(), []
    for i, r in enumerate(ratios):
        st = update_flag(st, r, 0.0 if patterns is None else patterns[i], h)
        out.append(st.flagged)
    return out


def reference(ratios, patterns, h):
    """The rule as look-backs: up once the last raise_after windows were all in excess, down once the
    last clear_after windows were all clear (below the margin)."""
    exc = [r > h.raise_ratio or w > h.raise_pattern for r, w in zip(ratios, patterns)]
    clr = [r < h.clear_ratio and w < h.clear_pattern for r, w in zip(ratios, patterns)]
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
        patterns = rng.choice([0.0, 0.2, 0.4, 0.8], size=n, p=[0.5, 0.2, 0.2, 0.1]).tolist()
        assert run(ratios, patterns, h) == reference(ratios, patterns, h)


def test_the_thresholds_are_the_verdicts():
    from analysis.verdict import FAIL_RATIO, PATTERN_MARGIN

    h = Hysteresis()
    assert h.raise_ratio == FAIL_RATIO and h.raise_pattern == PATTERN_MARGIN
    assert h.clear_ratio < h.raise_ratio and h.clear_pattern < h.raise_pattern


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
    assert run([1.0, 1.0, 1.0], patterns=[0.8, 0.8, 0.8])[-1] is True         # a pattern in time counts as excess
    assert run([1.0] * 3 + [1.0] * 30, patterns=[0.8] * 3 + [0.4] * 30)[-1] is True   # above the pattern's margin: holds


def test_bad_thresholds_are_refused_in_words():
    with pytest.raises(ValueError, match="clear_ratio = 4"):
        Hysteresis(clear_ratio=4.0)
    with pytest.raises(ValueError, match="clear_after = 0"):
        Hysteresis(clear_after=0)
    with pytest.raises(ValueError, match="clear_pattern = 0.6"):
        Hysteresis(clear_pattern=0.6)


@pytest.fixture
def monitor():
    from plant.rig import load_rig

    mon = ModelMonitor(SimpleNamespace(rig=load_rig("flexarm-default"), session_id="s"))
    ny = len(mon.names)
    mon.set_noise(np.full(ny, 1e-3), np.full(ny, 2e-3))     # σ = 1e-3, innovation band 2e-3 (SI)
    return mon


def feed(mon, seconds, size, rng):
    """Innovations of ``size`` × the band: their moving RMS is ≈ ``size`` bands."""
    n = int(round(seconds / mon.h))
    mon._push(size * mon.innovation_std * rng.standard_normal((n, len(mon.names))))


def test_the_monitor_on_windows_of_known_statistics(monitor):
    rng = np.random.default_rng(3)
    mon = monitor
    feed(mon, 6.0, 1.0, rng)                                 # sensor noise alone: ≈ 1 band
    assert mon.state == "watching" and mon.flagged == 0 and mon.checked >= 6.0 / STEP_S - WINDOW_S / STEP_S
    assert 0.8 < mon.last["peak_ratio"] < 1.5 and mon.last["pattern_ratio"] < Hysteresis().clear_pattern
    feed(mon, 6.0, 4.0, rng)                                 # 4× the band: the verdict's failure window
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


def test_a_pattern_in_time_the_size_of_the_noise_is_flagged(monitor):
    """A sinusoid half the size of the innovation band hides in the RMS (≈ 1.1 bands) but an AR predictor
    forecasts it: the verdict's "not white" (band test failed and a predictable part above half the noise)."""
    rng = np.random.default_rng(5)
    mon = monitor
    n = int(round(6.0 / mon.h))
    t = np.arange(n) * mon.h
    wave = 0.9 * np.sqrt(2) * mon.innovation_std * np.sin(2 * np.pi * 7.0 * t)[:, None]   # RMS 0.9 band = 1.8 σ
    mon._push(mon.innovation_std * rng.standard_normal((n, len(mon.names))) + wave)
    assert mon.last["peak_ratio"] < Hysteresis().raise_ratio                     # no failure window …
    assert mon.last["pattern_ratio"] > Hysteresis().raise_pattern                # … but a pattern
    assert mon.state == "missing-physics"


def _rows(rig, rec):
    from drivers import telemetry

    names = telemetry.names(rig.kind)
    R = np.zeros((rec.n, len(names)))
    for i, c in enumerate(names):
        if c in rec.columns:
            R[:, i] = rec.columns[c]
    return R


def _watch(rig, rec, batch=100):
    mon = ModelMonitor(SimpleNamespace(rig=rig, session_id=None))
    R = _rows(rig, rec)
    flags = []
    for k in range(0, len(R), batch):
        before = mon.checked
        mon.on_rows(R[k:k + batch], k, 0)
        if mon.checked > before:
            flags.append(mon.flag.flagged)
    return mon, flags


def _bang(rig):
    peak = rig.motor.peak_torque

    def ctl(k, t, y):
        ref = 0.8 * np.sign(np.sin(2 * np.pi * 0.25 * t))
        return float(np.clip(4.0 * (ref - y[0]) - 0.6 * y[1], -peak, peak))
    return ctl


def test_records_quiet_when_nothing_is_missing_flagged_steadily_when_something_is():
    """12 s of the simulator under a bang-bang PD: nothing hidden, never flagged; structural damping the
    rig leaves out (ζ = 0.015), raised once and never dropped (one transition: no flicker). The monitor's
    error scale is the analysis's on the same record (its noise from the first 2 s, so within 15 %)."""
    from analysis.data import prepare
    from plant.rig import load_rig
    from plant.simulate import simulate

    rig = load_rig("flexarm-default")
    clean = simulate(rig, _bang(rig), 12.0, seed=3)
    mon, flags = _watch(rig, clean)
    assert len(flags) >= 15 and not any(flags) and mon.flagged == 0 and mon.state == "watching"
    assert mon.scale() == pytest.approx(prepare(rig, clean).scale, rel=0.15)

    damped = simulate(rig, _bang(rig), 12.0, ["modal_damping:ratio=0.015"], seed=3)
    mon, flags = _watch(rig, damped)
    first = flags.index(True)
    assert first == Hysteresis().raise_after - 1 and all(flags[first:])
    assert sum(a != b for a, b in zip(flags, flags[1:])) == 1
    assert "missing something" in mon.view()["message"]
