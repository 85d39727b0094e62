"""The recorder: ticks in from the loop's side, chunks out to the store on a writer thread.

The caller (the web process reading the loop's shared-memory ring) calls
:meth:`Recorder.append` with blocks of ticks. ``append`` only copies rows into
a chunk buffer (``chunk_seconds`` of samples) and, when it is full, hands the
chunk to the writer thread through a queue; it never waits for the database.

Back-pressure is a budget of ``max_queue_chunks`` chunks handed over but not
yet committed. When it is spent (storage fell behind) the chunk is dropped,
the loop side carries on, and the session gets an explicit gap row (first and
last missing sample's t and cycle, how many). The same budget bounds what a
``kill -9`` can lose: at most ``max_queue_chunks + 1`` chunks, 0.9 s with the
defaults (0.1 s chunks, 8 in flight). A partly filled chunk is handed over
after ``flush_seconds`` (wall clock) even when the rate is low.

Ticks missing from what the recorder is fed (a jump in the ``cycle`` column:
the ring overran before the reader got there) are recorded as gaps too, with
reason ``source``.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sessions import chunks as codec
from sessions.store import SessionStore, encode_block

log = logging.getLogger(__name__)

_STOP = object()
_MAX_BATCH = 64          # chunks per transaction: batches grow only when storage is behind
_RETRIES = (0.05, 0.2)   # s between attempts at a failed write before its chunks become a gap


@dataclass(frozen=True)
class RecorderStats:
    """Counts since start, in samples (rows) unless named otherwise."""

    appended: int
    written: int
    dropped: int
    missing_upstream: int
    gaps: int
    queued_chunks: int
    write_errors: int


class Recorder:
    """Record ticks of one session.

    Parameters
    ----------
    store : the session store
    session_id : an open session (``store.create_session``)
    channels : tick column names, ``t`` first (e.g. ``drivers.telemetry.names(kind)``)
    chunk_seconds : samples per chunk = round(chunk_seconds × rate_hz)
    rate_hz : the loop rate, Hz
    max_queue_chunks : chunks handed to the writer and not yet committed
    flush_seconds : hand over a partly filled chunk after this long (wall clock)
    codec : chunk codec (:mod:`sessions.chunks`)

    ``append`` belongs to one thread (the one feeding ticks); ``event`` and
    ``gap`` may be called from any thread.
    """

    def __init__(self, store: SessionStore, session_id: str, channels: list[str], chunk_seconds: float = 0.1,
                 rate_hz: float = 1000.0, max_queue_chunks: int = 8, flush_seconds: float = 0.25,
                 codec: str = codec.DEFAULT_CODEC):
        channels = [str(c) for c in channels]
        if not channels or channels[0] != "t":
            raise ValueError(f"channels must start with 't' (time, s), got {channels[:3]}")
        if not (math.isfinite(rate_hz) and rate_hz > 0 and math.isfinite(chunk_seconds) and chunk_seconds > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}, chunk_seconds = {chunk_seconds!r}: must be > 0")
        if max_queue_chunks < 1:
            raise ValueError(f"max_queue_chunks = {max_queue_chunks!r}: must be >= 1")
        self.store, self.session_id, self.channels = store, session_id, channels
        self.rate_hz, self.codec, self.flush_seconds = float(rate_hz), codec, float(flush_seconds)
        self._ncols = len(channels)
        self._chunk_rows = max(1, int(round(chunk_seconds * rate_hz)))
        self._ci = channels.index("cycle") if "cycle" in channels else None
        self._budget = threading.BoundedSemaphore(max_queue_chunks)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._buf = np.empty((self._chunk_rows, self._ncols))
        self._fill = 0
        self._buf_since = 0.0
        self._seq = 0
        self._gap: dict[str, Any] | None = None      # dropped rows not yet reported
        self._last: np.ndarray | None = None         # last row appended (for cycle continuity)
        self._thread: threading.Thread | None = None
        self._closed = False
        self._lock = threading.Lock()                # guards the counters the writer updates
        self._appended = self._written = self._dropped = self._missing = self._ngaps = self._errors = 0
        self._queued = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Recorder":
        """Fix the session's channels and start the writer thread (idempotent)."""
        if self._thread is None:
            self.store.set_channels(self.session_id, self.channels, self.rate_hz)
            self._thread = threading.Thread(target=self._run, name=f"recorder-{self.session_id[:8]}",
                                            daemon=True)
            self._thread.start()
        return self

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, exc_type, *_):
        self.close("error" if exc_type else "stopped")

    def close(self, end_reason: str = "stopped", timeout: float = 30.0) -> None:
        """Flush what is buffered, wait for the writer, then close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is None:
            self.start()
        if self._fill:
            # closing is off the loop's path, so the last chunk may wait for room
            self._emit(block_for=timeout)
        self._report_gap()
        self._q.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("recorder %s: writer did not finish within %.0f s", self.session_id, timeout)
        self.store.close_session(self.session_id, end_reason)

    # ------------------------------------------------------------------ loop side
    def append(self, rows: np.ndarray) -> None:
        """Add ticks: (n, C) float64 rows in ``channels`` order (or one (C,) row). Never waits for storage."""
        if self._closed:
            raise RuntimeError(f"recorder {self.session_id}: closed")
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim == 1:
            rows = rows[None, :]
        if rows.ndim != 2 or rows.shape[1] != self._ncols:
            raise ValueError(f"rows of shape {rows.shape}: expected (n, {self._ncols})")
        n = rows.shape[0]
        if n == 0:
            return
        if self._ci is not None:
            self._check_cycles(rows)
        self._last = rows[-1].copy()
        self._appended += n
        i = 0
        while i < n:
            if self._fill == 0:
                self._buf_since = time.monotonic()
            take = min(n - i, self._chunk_rows - self._fill)
            self._buf[self._fill:self._fill + take] = rows[i:i + take]
            self._fill += take
            i += take
            if self._fill == self._chunk_rows:
                self._emit()
        if self._fill and time.monotonic() - self._buf_since >= self.flush_seconds:
            self._emit()

    def event(self, t: float | None, kind: str, payload: Any = None) -> None:
        """A timed event (setpoint, gains …), written in order with the samples. Never waits."""
        self._q.put(("event", (t, kind, payload)))

    def gap(self, samples_lost: int, t_from: float | None = None, t_to: float | None = None,
            cycle_from: int | None = None, cycle_to: int | None = None, reason: str = "source") -> None:
        """Record samples the caller knows it lost before they reached the recorder."""
        self._report_gap()
        with self._lock:
            self._missing += int(samples_lost)
            self._ngaps += 1
        self._q.put(("gap", {"t_from": t_from, "t_to": t_to, "cycle_from": cycle_from, "cycle_to": cycle_to,
                             "samples_lost": int(samples_lost), "reason": reason}))

    @property
    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(self._appended, self._written, self._dropped, self._missing, self._ngaps,
                                 self._queued, self._errors)

    def _check_cycles(self, rows: np.ndarray) -> None:
        ci = self._ci
        cyc = rows[:, ci]
        if self._last is not None and cyc[0] != self._last[ci] + 1:
            self._source_gap(self._last, rows[0])
        if len(cyc) > 1:
            for k in np.flatnonzero(np.diff(cyc) != 1):
                self._source_gap(rows[k], rows[k + 1])

    def _source_gap(self, before: np.ndarray, after: np.ndarray) -> None:
        ci, h = self._ci, 1.0 / self.rate_hz
        lost = int(after[ci] - before[ci] - 1)
        if lost <= 0:   # a repeated or backwards cycle is the caller's bug, not a gap
            log.warning("recorder %s: cycle %g after %g", self.session_id, after[ci], before[ci])
            return
        self.gap(lost, t_from=float(before[0] + h), t_to=float(after[0] - h),
                 cycle_from=int(before[ci] + 1), cycle_to=int(after[ci] - 1), reason="source")

    def _emit(self, block_for: float | None = None) -> None:
        block = self._buf[:self._fill].copy()
        self._fill = 0
        ok = self._budget.acquire(timeout=block_for) if block_for else self._budget.acquire(blocking=False)
        if not ok:
            self._drop(block, "overflow")
            return
        self._report_gap()
        with self._lock:
            self._queued += 1
        self._q.put(("chunk", block))

    def _drop(self, block: np.ndarray, reason: str) -> None:
        ci = self._ci
        with self._lock:
            self._dropped += len(block)
            g = self._gap
            if g is None or g["reason"] != reason:
                if g is not None:
                    self._gap = None
                    self._q.put(("gap", g))
                self._ngaps += 1
                g = self._gap = {"t_from": float(block[0, 0]), "cycle_from": None if ci is None else int(block[0, ci]),
                                 "samples_lost": 0, "reason": reason}
            g["t_to"] = float(block[-1, 0])
            g["cycle_to"] = None if ci is None else int(block[-1, ci])
            g["samples_lost"] += len(block)

    def _report_gap(self) -> None:
        with self._lock:
            g, self._gap = self._gap, None
        if g is not None:
            self._q.put(("gap", g))

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        stop = False
        while not stop:
            items = [self._q.get()]
            while len(items) < _MAX_BATCH:
                try:
                    items.append(self._q.get_nowait())
                except queue.Empty:
                    break
            blocks, gaps, events = [], [], []
            for it in items:
                if it is _STOP:
                    stop = True
                elif it[0] == "chunk":
                    blocks.append(encode_block(self._seq, it[1], self.codec))
                    self._seq += 1
                elif it[0] == "gap":
                    gaps.append(it[1])
                else:
                    events.append(it[1])
            self._write(blocks, gaps, events)

    def _write(self, blocks: list, gaps: list, events: list) -> None:
        if not (blocks or gaps or events):
            return
        for attempt, pause in enumerate((*_RETRIES, None)):
            try:
                self.store.write_batch(self.session_id, blocks, gaps, events)
                break
            except Exception as exc:  # any storage failure: the loop side must never see it
                with self._lock:
                    self._errors += 1
                if pause is None:
                    log.error("recorder %s: write failed %d times, %d samples lost: %s", self.session_id,
                              attempt + 1, sum(b[1].shape[0] for b in blocks), exc)
                    self._write_failed(blocks, gaps, events, exc)
                    return
                time.sleep(pause)
        with self._lock:
            self._written += sum(b[1].shape[0] for b in blocks)
            self._queued -= len(blocks)
        for _ in blocks:
            self._budget.release()

    def _write_failed(self, blocks: list, gaps: list, events: list, exc: Exception) -> None:
        # the chunks are gone; what was lost is itself recorded (with the gaps
        # and events of the batch) when storage answers again
        lost = [b[1] for b in blocks]
        with self._lock:
            self._queued -= len(blocks)
        for _ in blocks:
            self._budget.release()
        if lost:
            with self._lock:
                self._dropped += sum(len(b) for b in lost)
                self._ngaps += 1
            ci = self._ci
            gaps = [*gaps, {"t_from": float(lost[0][0, 0]), "t_to": float(lost[-1][-1, 0]),
                            "cycle_from": None if ci is None else int(lost[0][0, ci]),
                            "cycle_to": None if ci is None else int(lost[-1][-1, ci]),
                            "samples_lost": sum(len(b) for b in lost),
                            "reason": f"storage-error: {type(exc).__name__}"}]
        for g in gaps:
            self._q.put(("gap", g))
        for e in events:
            self._q.put(("event", e))
