"""The loop's watchdog in milliseconds (issue 17): whole cycles at the rig's rate, never fewer than 2."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from server.settings import LoopSettings, Settings


def test_the_default_budget_is_10_ms_in_whole_cycles():
    loop = LoopSettings()
    assert loop.watchdog_ms == 10.0 and loop.watchdog_cycles is None
    assert loop.watchdog_for(1e-3) == 10          # 1 kHz
    assert loop.watchdog_for(4e-3) == 3           # 250 Hz: 12 ms, the budget rounded up
    assert loop.watchdog_for(2e-2) == 2           # 50 Hz: never one cycle (one-cycle-old data is not stale)
    assert LoopSettings(watchdog_cycles=100).watchdog_for(1e-3) == 100


@given(ms=st.floats(0.01, 1000.0), rate=st.floats(1.0, 20000.0))
def test_the_watchdog_covers_the_budget_by_less_than_a_cycle(ms, rate):
    n = LoopSettings(watchdog_ms=ms).watchdog_for(1.0 / rate)
    covered = n / rate * 1e3
    assert n >= 2 and (covered >= ms * (1 - 1e-9) or n == 2) and (n == 2 or covered - ms < 1e3 / rate + 1e-9)


@pytest.mark.parametrize("bad", [0, -5, 5000, float("nan")])
def test_a_bad_watchdog_names_the_field(bad, monkeypatch):
    monkeypatch.setenv("ARMLAB_LOOP__WATCHDOG_MS", str(bad))
    with pytest.raises(ValidationError, match="watchdog_ms"):
        Settings()
