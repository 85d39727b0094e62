"""The tick ring: shared memory between the loop process (one writer) and the
web process (any number of readers, each at its own pace).

Layout of the segment (all 8-byte words)::

    ints   (16 × int64)    magic, capacity, n_cols, write_seq, loop counters …, E-stop flag
    floats (16 × float64)  t0 (loop clock), nominal period …, when the E-stop flag was set
    rows   (capacity × n_cols float64)  tick rows, columns as drivers.telemetry

The writer stores row ``seq`` at ``seq % capacity`` and only then publishes
``write_seq = seq + 1``. A reader copies the rows it has not seen and reads
``write_seq`` again afterwards: rows the writer may have overwritten while they
were copied (older than ``write_seq − capacity``) are discarded and counted as
dropped, so a reader never returns a torn row. A reader that falls more than
``capacity`` rows behind loses the oldest rows, never slows the writer, and is
told how many it lost.

The E-stop flag (``I_ESTOP``) goes the other way: any thread of the web
process sets it (:meth:`TickRing.request_estop`) without a pipe or the event
loop in between, and the loop reads it at the start of every cycle: the first
cycle that starts after it was set writes zero torque and ends the run with
reason ``estop``. The flag is only ever set, never cleared (a ring serves one
experiment).

On x86-64 (total store order) a reader that sees ``write_seq`` also sees the
row stores made before it, so a published row is complete; on weakly ordered
CPUs that is not guaranteed by numpy's plain stores, which is one more reason
the default ring (32 s at 1 kHz) is far larger than any reader's lag.
"""

from __future__ import annotations

import time
from multiprocessing import shared_memory

import numpy as np

MAGIC = 0x41524D4C52494E47  # "ARMLRING"
N_INTS, N_FLOATS = 16, 16

# int slots
I_MAGIC, I_CAPACITY, I_NCOLS, I_WRITE_SEQ = 0, 1, 2, 3
I_CYCLES, I_OVERRUNS, I_STATE, I_REASON = 4, 5, 6, 7
I_POLICY, I_PRIORITY, I_STALE, I_PID = 8, 9, 10, 11
I_LATE_1MS, I_HEARTBEAT, I_ESTOP = 12, 13, 14
# float slots
F_T0, F_PERIOD, F_WORST_LATENESS, F_ESTOP_AT = 0, 1, 2, 3   # F_ESTOP_AT: time.monotonic() of request_estop

#: loop states in I_STATE
STATES = ("starting", "running", "stopped", "failed")


class TickRing:
    """A shared-memory ring of float64 tick rows (see the module docstring)."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool):
        self.shm, self.owner = shm, owner
        buf = shm.buf
        self.ints = np.ndarray((N_INTS,), dtype=np.int64, buffer=buf, offset=0)
        self.floats = np.ndarray((N_FLOATS,), dtype=np.float64, buffer=buf, offset=8 * N_INTS)
        if self.ints[I_MAGIC] != MAGIC:
            raise ValueError(f"shared memory {shm.name!r} is not a tick ring")
        self.capacity = int(self.ints[I_CAPACITY])
        self.n_cols = int(self.ints[I_NCOLS])
        self.rows = np.ndarray((self.capacity, self.n_cols), dtype=np.float64, buffer=buf,
                               offset=8 * (N_INTS + N_FLOATS))

    @classmethod
    def create(cls, n_cols: int, capacity: int = 1 << 15) -> "TickRing":
        if n_cols < 1 or capacity < 2:
            raise ValueError(f"n_cols = {n_cols}, capacity = {capacity}: need n_cols >= 1 and capacity >= 2")
        size = 8 * (N_INTS + N_FLOATS + capacity * n_cols)
        shm = shared_memory.SharedMemory(create=True, size=size)
        ints = np.ndarray((N_INTS,), dtype=np.int64, buffer=shm.buf)
        ints[:] = 0
        ints[I_CAPACITY], ints[I_NCOLS] = capacity, n_cols
        np.ndarray((N_FLOATS,), dtype=np.float64, buffer=shm.buf, offset=8 * N_INTS)[:] = np.nan
        ints[I_MAGIC] = MAGIC
        del ints
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> "TickRing":
        return cls(shared_memory.SharedMemory(name=name), owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    # ---- writer (the loop process)
    def append(self, row: np.ndarray) -> None:
        """Store one row (n_cols,) and publish it."""
        seq = int(self.ints[I_WRITE_SEQ])
        self.rows[seq % self.capacity] = row
        self.ints[I_WRITE_SEQ] = seq + 1

    # ---- E-stop (set by the web process, read by the loop every cycle)
    def request_estop(self) -> int:
        """Set the E-stop flag; returns ``write_seq`` at that moment (the loop's next row or the one after
        it is the zero-torque stop). Safe from any thread; idempotent (the first time is kept)."""
        seq = int(self.ints[I_WRITE_SEQ])
        if not self.ints[I_ESTOP]:
            self.floats[F_ESTOP_AT] = time.monotonic()
            self.ints[I_ESTOP] = 1
        return seq

    @property
    def estop_flag(self) -> np.ndarray:
        """(1,) int64 view of the flag, for the loop's per-cycle check (no allocation)."""
        return self.ints[I_ESTOP:I_ESTOP + 1]

    @property
    def write_seq(self) -> int:
        """Rows written since the start (the next row's sequence number)."""
        return int(self.ints[I_WRITE_SEQ])

    # ---- readers
    def read_since(self, seq: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """Rows from sequence number ``seq`` on (copied); with ``max_rows``, only the newest ones.

        Returns ``(rows, first_seq, dropped)``: ``rows`` (n, n_cols), the sequence
        number of ``rows[0]``, and how many rows between ``seq`` and ``first_seq``
        were lost (overwritten before they were read).
        """
        end = self.write_seq
        start = max(seq, end - self.capacity + 1)   # keep one slot of margin against the writer
        if max_rows is not None and end - start > max_rows:
            start = end - max_rows
        n = end - start
        if n <= 0:
            return np.empty((0, self.n_cols)), seq, 0
        i0, i1 = start % self.capacity, end % self.capacity
        if i0 < i1 or i1 == 0:
            out = self.rows[i0:i0 + n].copy()
        else:
            out = np.concatenate((self.rows[i0:], self.rows[:i1]))
        safe = self.write_seq - self.capacity + 1     # rows before this may have been overwritten meanwhile
        if start < safe:
            cut = safe - start
            out, start = out[cut:], safe
        return out, start, max(0, start - seq)

    def latest(self, n: int) -> np.ndarray:
        """The last ``n`` rows (fewer if fewer were written)."""
        rows, _, _ = self.read_since(max(0, self.write_seq - n), max_rows=n)
        return rows

    def reader(self, from_start: bool = False) -> "RingReader":
        return RingReader(self, 0 if from_start else self.write_seq)

    # ---- lifetime
    def close(self) -> None:
        """Drop this process's mapping (views into it become invalid)."""
        self.rows = self.ints = self.floats = None  # type: ignore[assignment]
        try:
            self.shm.close()
        except BufferError:   # a caller still holds a view; the mapping goes with the process
            pass

    def unlink(self) -> None:
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass


class RingReader:
    """One consumer's position in a ring."""

    def __init__(self, ring: TickRing, seq: int):
        self.ring, self.seq = ring, seq
        self.dropped = 0

    def read(self, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """New rows since the last call: ``(rows, first_seq, dropped_now)``."""
        rows, first, dropped = self.ring.read_since(self.seq, max_rows)
        self.seq = first + len(rows)
        self.dropped += dropped
        return rows, first, dropped
