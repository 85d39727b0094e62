"""Checks shared by the CANopen driver tests (emulated devices on the virtual bus)."""

from __future__ import annotations

import time

import numpy as np


class Zero:
    """A controller that commands zero torque (1 input), whatever it measures."""

    def step(self, y, r):
        return np.zeros(1)


def check_late_replies_one_cycle_old(drv, rig, reply_delay_s: float = 0.150) -> None:
    """A device answering ``reply_delay_s`` after each SYNC while the driver waits less than that: every read
    after the first holds the previous SYNC's answer (data age 1, not fresh), and a loop with a 2-cycle
    watchdog runs without a stale cycle.

    A read that lasted less than the reply delay cannot hold this SYNC's answer: age 1, exactly. One stretched
    past it (this thread descheduled on a loaded machine) may truly be fresh, so it is not judged on age.
    """
    from server.loop import FakeClock, LoopRunner

    checked = 0
    for k in range(12):
        t0 = time.monotonic()
        m = drv.read()
        took = time.monotonic() - t0
        if k and took < reply_delay_s:
            assert m.age == 1 and not m.fresh, (k, m.age, took)
            checked += 1
        assert m.age <= 1
    assert checked >= 6, f"only {checked} of 11 reads were shorter than the reply delay"
    r = LoopRunner(drv, Zero(), rig.sampling.period, FakeClock(), rig=rig, watchdog_cycles=2)
    for _ in range(10):
        assert r.run_once(), r.stop_detail
    assert r.stale == 0
