"""The recorder: ticks in from the loop's side, through a local spool, into the store. Loses nothing.

The caller (the web process reading the loop's shared-memory ring) calls
:meth:`Recorder.append` with blocks of ticks. ``append`` only copies rows into
a chunk buffer (``chunk_seconds`` of samples) and, when it is full (or after
``flush_seconds`` of wall clock), hands the chunk to the **spooler** thread
through an unbounded queue; it never waits for a disk or a database.

The spooler appends every chunk, gap, event and finally the close to the
session's spool file (:mod:`sessions.spool`: append-only, a CRC-32 per
record; ``fsync`` when the queue is idle and at least every 50 ms while it is
not) under ``spool_dir``. The **drainer** thread
reads the spool back and copies it into the store in transactions of up to
64 records (:meth:`SessionStore.apply_spool`); the store keeps the id of the
last record it holds in the same transaction, so every record is stored
exactly once whatever fails in between. When the store is slow (a held write
lock), the spool simply grows; when it is unreachable (PostgreSQL gone), the
drainer waits until the store is back (its schema checked) and carries on,
and if the database came back empty the session is refilled from record 0.
The spool file is deleted once the close is stored. After a ``kill -9``,
what reached the file (the OS keeps it; only a power cut can lose the last
unsynced batch) is stored at the next start (:meth:`SessionStore.mark_unfinished_crashed`).

So samples are lost only when the spool itself cannot be written (a full
disk): those chunks become a gap with reason ``spool-error: …``. Ticks
missing from what the recorder is fed (a jump in the ``cycle`` column: the
ring overran before the reader got there) are gaps with reason ``source``.

Chunks carry a key: the session-wide index of their first sample (``seq`` in
``session_chunks``); the store does not insert a key twice.
"""

from __future__ import annotations

import logging
import math
import queue
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sessions.chunks import CODECS, DEFAULT_CODEC
from sessions import spool as sp
from sessions.store import SessionNotFound, SessionStore, SpoolRewind, StoreUnavailable
from sessions.tables import iso, now

log = logging.getLogger(__name__)

_STOP = object()
_SPOOL_BATCH = 256       # queue items per spool write and fsync (batches grow only when the disk is behind)
_DRAIN_BATCH = 64        # spool records per store transaction
_SYNC_SECONDS = 0.05     # longest time between fsyncs of the spool while records keep coming
_BACKOFF = (0.05, 1.0)   # s: first and longest pause before a failed store write is tried again


@dataclass(frozen=True)
class RecorderStats:
    """Counts since start, in samples (rows) unless named otherwise.

    ``dropped``: samples lost because the spool could not be written;
    ``missing_upstream``: samples missing in what the recorder was fed;
    ``queued_chunks``: chunks handed over and not yet in the store;
    ``spooled_chunks``: of those, chunks in the spool file;
    ``write_errors``: failed store transactions (each retried; nothing is lost by them).
    """

    appended: int
    written: int
    dropped: int
    missing_upstream: int
    gaps: int
    queued_chunks: int
    write_errors: int
    spooled_chunks: int = 0


class Recorder:
    """Record ticks of one session.

    Parameters
    ----------
    store : the session store
    session_id : the session's id: an open session (``store.create_session``),
        or, with ``meta``, a new id (``uuid.uuid4().hex``) that the recorder
        creates in the store itself, so recording can start while the store
        is unavailable
    channels : tick column names, ``t`` first (e.g. ``drivers.telemetry.names(kind)``)
    chunk_seconds : samples per chunk = round(chunk_seconds × rate_hz)
    rate_hz : the loop rate, Hz
    max_queue_chunks : not used any more (chunks are spooled, never dropped); kept for callers
    flush_seconds : hand over a partly filled chunk after this long (wall clock)
    codec : chunk codec in the store (:mod:`sessions.chunks`)
    spool_dir : the spool's folder (default ``store.spool_dir``, the data folder's ``spool``)
    meta : the session's metadata as for ``store.create_session`` (see ``session_id``)

    ``append`` belongs to one thread (the one feeding ticks); ``event`` and
    ``gap`` may be called from any thread.
    """

    def __init__(self, store: SessionStore, session_id: str, channels: list[str], chunk_seconds: float = 0.1,
                 rate_hz: float = 1000.0, max_queue_chunks: int | None = None, flush_seconds: float = 0.25,
                 codec: str = DEFAULT_CODEC, spool_dir: Path | str | None = None,
                 meta: dict[str, Any] | None = None):
        channels = [str(c) for c in channels]
        if not channels or channels[0] != "t":
            raise ValueError(f"channels must start with 't' (time, s), got {channels[:3]}")
        if not (math.isfinite(rate_hz) and rate_hz > 0 and math.isfinite(chunk_seconds) and chunk_seconds > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}, chunk_seconds = {chunk_seconds!r}: must be > 0")
        if codec not in CODECS:
            raise ValueError(f"codec = {codec!r}: must be one of {', '.join(CODECS)}")
        self.store, self.session_id, self.channels = store, session_id, channels
        self.rate_hz, self.codec, self.flush_seconds = float(rate_hz), codec, float(flush_seconds)
        folder = spool_dir if spool_dir is not None else getattr(store, "spool_dir", None)
        if folder is None:
            folder = Path(tempfile.gettempdir()) / "armlab-spool"
            log.warning("recorder %s: the store has no data folder; spooling to %s", session_id, folder)
        self.spool_path = sp.path_for(folder, session_id)
        self._meta = meta
        self._ncols = len(channels)
        self._chunk_rows = max(1, int(round(chunk_seconds * rate_hz)))
        self._ci = channels.index("cycle") if "cycle" in channels else None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._buf = np.empty((self._chunk_rows, self._ncols))
        self._fill = 0
        self._buf_since = 0.0
        self._next_sample = 0                        # session-wide index of the next sample: the chunk key
        self._last: np.ndarray | None = None         # last row appended (for cycle continuity)
        self._spooler: threading.Thread | None = None
        self._drainer: threading.Thread | None = None
        self._writer: sp.SpoolWriter | None = None
        self._closed = False
        self._lock = threading.Lock()                # guards the counters and the spool's published end
        self._cond = threading.Condition(self._lock)
        self._synced_end = 0                         # bytes of the spool written (the drainer reads up to it)
        self._last_sync = 0.0
        self._spool_done = False                     # the spooler has written its last record
        self._drained = threading.Event()            # the close is in the store; the spool is gone
        self._pending: list[tuple[int, bytes]] = []  # non-chunk records a failed spool write kept back
        self._closed_directly = False                # the close went to the store past a failing spool
        self._appended = self._written = self._dropped = self._missing = self._ngaps = self._errors = 0
        # chunks: handed over, in the spool, lost to a failed spool write, in the store
        self._emitted = self._spooled = self._dropped_chunks = self._stored = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Recorder":
        """Open the spool and start the spooler and drainer threads (idempotent). Never waits for the store."""
        if self._spooler is None:
            meta = self._meta
            if meta is None:
                try:      # what is needed to recreate the session should the database lose it
                    meta = self.store.session_snapshot(self.session_id)
                except SessionNotFound:
                    raise
                except StoreUnavailable as exc:
                    log.warning("recorder %s: no snapshot of the session row (%s)", self.session_id, exc.reason)
            self._writer = sp.SpoolWriter(self.spool_path)
            first = []
            if self._writer.next_id == 0:
                first = [(sp.META, sp.json_payload(meta or {"id": self.session_id})),
                         (sp.CHANNELS, sp.json_payload({"channels": self.channels, "rate_hz": self.rate_hz}))]
            self._meta_row = meta
            if first:
                self._spool_write(first)
            register = getattr(self.store, "register_recorder", None)
            if register is not None:
                register(self)
            tag = self.session_id[:8]
            self._spooler = threading.Thread(target=self._spool_run, name=f"spool-{tag}", daemon=True)
            self._drainer = threading.Thread(target=self._drain_run, name=f"drain-{tag}", daemon=True)
            self._spooler.start()
            self._drainer.start()
        return self

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, exc_type, *_):
        self.close("error" if exc_type else "stopped")

    def close(self, end_reason: str = "stopped", timeout: float = 30.0) -> bool:
        """Flush what is buffered and spool the close; wait up to ``timeout`` s until it is in the store.

        Returns True when the session is closed in the store. False means the
        store is unavailable or slow: the drainer goes on in the background
        and closes the session when the store is back (or the next start
        does, from the spool, with this end reason). Idempotent.
        """
        if self._closed:
            return self._drained.is_set()
        self._closed = True
        if self._spooler is None:
            self.start()
        if self._fill:
            self._emit()
        self._q.put(("close", {"end_reason": str(end_reason), "ended_at": iso(now())}))
        self._q.put(_STOP)
        self._spooler.join()
        done = self._drained.wait(timeout)
        if not done:
            log.warning("recorder %s: the store has not taken the spool within %.0f s (%s); it is closed "
                        "when the store is back", self.session_id, timeout, self.store.health().get("reason")
                        if hasattr(self.store, "health") else "")
        return done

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
        with self._lock:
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
        self._q.put(("event", [t, kind, payload]))

    def gap(self, samples_lost: int, t_from: float | None = None, t_to: float | None = None,
            cycle_from: int | None = None, cycle_to: int | None = None, reason: str = "source") -> None:
        """Record samples the caller knows it lost before they reached the recorder."""
        with self._lock:
            self._missing += int(samples_lost)
            self._ngaps += 1
        self._q.put(("gap", {"t_from": t_from, "t_to": t_to, "cycle_from": cycle_from, "cycle_to": cycle_to,
                             "samples_lost": int(samples_lost), "reason": reason}))

    @property
    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(self._appended, self._written, self._dropped, self._missing, self._ngaps,
                                 self._emitted - self._stored - self._dropped_chunks, self._errors,
                                 self._spooled - self._stored)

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

    def _emit(self) -> None:
        block = self._buf[:self._fill].copy()
        self._fill = 0
        key = self._next_sample
        self._next_sample += len(block)
        with self._lock:
            self._emitted += 1
        self._q.put(("chunk", (key, block)))

    # ------------------------------------------------------------------ spooler thread
    def _spool_run(self) -> None:
        stop = False
        while not stop:
            items = [self._q.get()]
            while len(items) < _SPOOL_BATCH:
                try:
                    items.append(self._q.get_nowait())
                except queue.Empty:
                    break
            records: list[tuple[int, bytes]] = []
            for it in items:
                if it is _STOP:
                    stop = True
                elif it[0] == "chunk":
                    records.append((sp.CHUNK, sp.chunk_payload(*it[1])))
                elif it[0] == "gap":
                    records.append((sp.GAP, sp.json_payload(it[1])))
                elif it[0] == "event":
                    records.append((sp.EVENT, sp.json_payload(it[1])))
                else:
                    records.append((sp.CLOSE, sp.json_payload(it[1])))
            self._spool_write(records)
        try:
            self._writer.sync()
        except sp.SpoolError as exc:
            log.error("recorder %s: %s", self.session_id, exc)
        if self._pending:
            self._write_past_spool()
        self._writer.close()
        with self._cond:
            self._spool_done = True
            self._cond.notify_all()

    def _spool_write(self, records: list[tuple[int, bytes]]) -> None:
        """Append one batch (and fsync); on failure keep the small records and turn the chunks into a gap."""
        records = self._pending + records
        self._pending = []
        n_chunks = sum(1 for k, _ in records if k == sp.CHUNK)
        try:
            self._writer.append(records)
            # fsync once the queue is idle, or every _SYNC_SECONDS while it is not: a killed process loses
            # nothing written (the OS has it); fsync is for a power cut, and a slow one must not hold back
            # the next write
            t = time.monotonic()
            if self._q.empty() or t - self._last_sync >= _SYNC_SECONDS:
                self._writer.sync()
                self._last_sync = t
        except sp.SpoolError as exc:
            lost = [sp.Record(0, k, p, 0, 0).chunk()[1] for k, p in records if k == sp.CHUNK]
            keep = [(k, p) for k, p in records if k != sp.CHUNK]
            if lost:
                ci = self._ci
                n = sum(len(b) for b in lost)
                log.error("recorder %s: spool write failed, %d samples lost: %s", self.session_id, n, exc)
                keep.insert(0, (sp.GAP, sp.json_payload({
                    "t_from": float(lost[0][0, 0]), "t_to": float(lost[-1][-1, 0]),
                    "cycle_from": None if ci is None else int(lost[0][0, ci]),
                    "cycle_to": None if ci is None else int(lost[-1][-1, ci]),
                    "samples_lost": n, "reason": f"spool-error: {exc.strerror or exc}"})))
                with self._lock:
                    self._dropped += n
                    self._ngaps += 1
                    self._dropped_chunks += len(lost)
            self._pending = keep      # tried again with the next batch (the disk may have room by then)
            return
        with self._cond:
            self._spooled += n_chunks
            self._synced_end = self._writer.end
            self._cond.notify_all()

    def _write_past_spool(self) -> None:
        """At the end, records the spool never took (its gaps, events, the close) go to the store directly."""
        gaps, events, close, channels = [], [], None, None
        for k, p in self._pending:
            r = sp.Record(0, k, p, 0, 0)
            if k == sp.CHANNELS:
                channels = r.json()
            elif k == sp.GAP:
                gaps.append(r.json())
            elif k == sp.EVENT:
                events.append(tuple(r.json()))
            elif k == sp.CLOSE:
                close = r.json()
        try:
            if channels is not None:
                self.store.set_channels(self.session_id, channels["channels"], channels["rate_hz"])
            self.store.write_batch(self.session_id, [], gaps, events)
            if close is not None:
                self.store.close_session(self.session_id, close["end_reason"], close.get("ended_at"))
                self._closed_directly = True
            self._pending = []
        except Exception as exc:   # the disk and the store both failed: say so, nothing else can be done
            log.error("recorder %s: %d records neither spooled nor stored: %s", self.session_id,
                      len(self._pending), exc)

    # ------------------------------------------------------------------ drainer thread
    def _drain_run(self) -> None:
        pos = 0                      # byte offset of the next record to store
        first_id = 0                 # id of the record at pos
        pause = _BACKOFF[0]
        closed_in_store = False
        while True:
            with self._cond:
                while self._synced_end <= pos and not self._spool_done:
                    self._cond.wait()
                end, finished = self._synced_end, self._spool_done
            if pos >= end and finished:
                break
            records = list(sp.read_records(self.spool_path, pos, end, _DRAIN_BATCH))
            if not records or records[0].id != first_id:
                log.error("recorder %s: spool unreadable at byte %d", self.session_id, pos)
                break
            try:
                self.store.apply_spool(self.session_id, records, self._meta_row, self.codec)
            except SpoolRewind as rw:
                # the store holds less than we had stored (a recreated database): go back to its mark
                offsets = self._writer.offsets
                first_id = rw.mark + 1
                pos = offsets[first_id] if first_id < len(offsets) else end
                held = [r for r in sp.read_records(self.spool_path, 0, pos) if r.kind == sp.CHUNK]
                with self._lock:
                    self._stored = len(held)
                    self._written = sum(r.chunk()[1].shape[0] for r in held)
                log.warning("recorder %s: the store has records up to %d only; storing again from there",
                            self.session_id, rw.mark)
                continue
            except StoreUnavailable:
                with self._lock:
                    self._errors += 1
                self.store.wait_available()
                if getattr(self.store, "closed", False):
                    break
                continue
            except Exception as exc:   # busy (a held lock), a timeout …: the records wait in the spool
                with self._lock:
                    self._errors += 1
                if getattr(self.store, "closed", False):
                    break
                log.warning("recorder %s: store write failed (%s: %s); retrying in %.2f s", self.session_id,
                            type(exc).__name__, str(exc).splitlines()[0] if str(exc) else "", pause)
                time.sleep(pause)      # a back-off between attempts at a database, not a wait for a thread
                pause = min(2 * pause, _BACKOFF[1])
                continue
            pause = _BACKOFF[0]
            n_chunks = sum(1 for r in records if r.kind == sp.CHUNK)
            n_rows = sum(r.chunk()[1].shape[0] for r in records if r.kind == sp.CHUNK)
            with self._lock:
                self._written += n_rows
                self._stored += n_chunks
            closed_in_store = closed_in_store or any(r.kind == sp.CLOSE for r in records)
            pos, first_id = records[-1].end, records[-1].id + 1
        unregister = getattr(self.store, "unregister_recorder", None)
        if unregister is not None:
            unregister(self)
        if (closed_in_store or self._closed_directly) and not self._pending:
            if self.spool_path.is_file():
                self.spool_path.unlink()
            self._drained.set()
