"""Event-loop lag probe: how late the web process's asyncio loop runs a timer.

A callback asks ``loop.call_later(interval)`` for itself over and over; the
lag of one round is how much later than asked it actually ran
(``time.monotonic()`` at the call − the due time). Any work that holds the
event loop's thread (a CPU-bound handler, a blocking call, a long GIL hold by
another thread) shows up as lag of the round it delays. The last ``window_s``
seconds of rounds are kept in a fixed array (no allocation per round); a stall
of S seconds is one round of lag S, so it stays in ``max_ms`` for the window.

``GET /api/status`` reports ``web.loop_lag_p99_ms`` and ``web.loop_lag_max_ms``.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np


class LoopLagProbe:
    """Rolling window of event-loop lag (see the module docstring).

    Parameters
    ----------
    interval : s between rounds (10 ms)
    window_s : s of rounds kept (at most ``window_s / interval`` rounds)
    """

    def __init__(self, interval: float = 0.010, window_s: float = 60.0):
        if not (interval > 0 and window_s >= interval):
            raise ValueError(f"interval = {interval!r}, window_s = {window_s!r}: need 0 < interval <= window_s")
        self.interval = float(interval)
        self._lag = np.zeros(int(math.ceil(window_s / interval)))   # s, ring of the last rounds
        self._t = np.zeros_like(self._lag)                         # monotonic time each round ran
        self._n = 0                                                # rounds so far
        self.window_s = float(window_s)
        self._handle: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._due = 0.0

    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> "LoopLagProbe":
        """Start probing ``loop`` (default: the running one); call on the loop's thread."""
        self._loop = loop or asyncio.get_running_loop()
        self._schedule()
        return self

    def stop(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _schedule(self) -> None:
        self._due = time.monotonic() + self.interval
        self._handle = self._loop.call_later(self.interval, self._round)

    def _round(self) -> None:
        now = time.monotonic()
        i = self._n % len(self._lag)
        self._lag[i] = max(0.0, now - self._due)
        self._t[i] = now
        self._n += 1
        self._schedule()

    @property
    def rounds(self) -> int:
        return self._n

    def stats(self, window_s: float | None = None) -> dict[str, float | int | None]:
        """``loop_lag_p99_ms``, ``loop_lag_max_ms`` over the last ``window_s`` (default and at most the
        probe's window), and the rounds they cover. Safe from any thread."""
        w = self.window_s if window_s is None else min(float(window_s), self.window_s)
        n = min(self._n, len(self._lag))
        lag, t = self._lag[:n].copy(), self._t[:n].copy()
        lag = lag[t >= time.monotonic() - w]
        if not len(lag):
            return {"loop_lag_p99_ms": None, "loop_lag_max_ms": None, "loop_lag_rounds": 0, "loop_lag_window_s": w}
        return {"loop_lag_p99_ms": round(float(np.percentile(lag, 99)) * 1e3, 3),
                "loop_lag_max_ms": round(float(lag.max()) * 1e3, 3), "loop_lag_rounds": int(len(lag)),
                "loop_lag_window_s": w}
