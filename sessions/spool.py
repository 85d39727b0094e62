"""The recorder's spool: an append-only write-ahead file per session, under the data folder.

Everything a :class:`sessions.recorder.Recorder` records (the session's row,
its channels, every chunk of samples, gaps, events and the close) is first
appended here, then copied into the store; the store remembers the id of the
last record it holds (``sessions.spool_mark``, in the same transaction as the
records), so a record is applied exactly once whatever fails in between, and
a store that lost everything (a dropped database) is refilled from record 0.

File format (little-endian), one record after the other::

    magic  4 bytes  b"ASP1"
    id     int64    0, 1, 2 … in file order
    kind   uint8    META, CHANNELS, CHUNK, GAP, EVENT, CLOSE
    pad    3 bytes
    length uint32   payload bytes
    crc32  uint32   of bytes 4..20 of this header (id, kind, pad, length) and the payload
    payload

``CHUNK`` payloads are ``<qII`` (the chunk's key: the session-wide index of
its first sample; n rows; C channels) and the n × C float64 rows in C order;
the others are UTF-8 JSON. A record whose header or checksum does not match
(the torn tail of a write cut by a crash) ends the file: :func:`scan` finds
the last good record and :class:`SpoolWriter` cuts the rest before appending.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

MAGIC = b"ASP1"
_HEAD = struct.Struct("<4sqB3xII")    # magic, id, kind, length, crc
_CHUNK = struct.Struct("<qII")        # first sample index, rows, channels
META, CHANNELS, CHUNK, GAP, EVENT, CLOSE = 1, 2, 3, 4, 5, 6
KIND_NAMES = {META: "meta", CHANNELS: "channels", CHUNK: "chunk", GAP: "gap", EVENT: "event", CLOSE: "close"}
SUFFIX = ".spool"
_MAX_PAYLOAD = 1 << 30   # a length beyond this is a torn header, not a record


class SpoolError(OSError):
    """Appending to the spool failed (the disk is full, the file is gone …)."""


@dataclass(frozen=True)
class Record:
    """One spool record: its id, kind, payload bytes and where it lies in the file (bytes)."""

    id: int
    kind: int
    payload: bytes
    offset: int
    end: int

    def json(self) -> Any:
        return json.loads(self.payload.decode("utf-8"))

    def chunk(self) -> tuple[int, np.ndarray]:
        """A CHUNK record's (first sample index, (n, C) float64 block)."""
        first, n, ncols = _CHUNK.unpack_from(self.payload)
        block = np.frombuffer(self.payload, "<f8", count=n * ncols, offset=_CHUNK.size).reshape(n, ncols)
        return first, block


def path_for(spool_dir: Path | str, session_id: str) -> Path:
    return Path(spool_dir) / f"{session_id}{SUFFIX}"


def encode(rid: int, kind: int, payload: bytes) -> bytes:
    head = _HEAD.pack(MAGIC, rid, kind, len(payload), 0)
    crc = zlib.crc32(payload, zlib.crc32(head[4:20]))
    return _HEAD.pack(MAGIC, rid, kind, len(payload), crc) + payload


def chunk_payload(first: int, block: np.ndarray) -> bytes:
    block = np.ascontiguousarray(block, dtype="<f8")
    return _CHUNK.pack(int(first), block.shape[0], block.shape[1]) + block.tobytes()


def json_payload(obj: Any) -> bytes:
    from sessions.tables import dumps

    return dumps(obj).encode("utf-8")


def read_records(path: Path | str, start: int = 0, stop: int | None = None, max_records: int | None = None
                 ) -> Iterator[Record]:
    """The valid records from byte ``start`` (a record boundary) up to byte ``stop``.

    Stops at the first record that is incomplete or fails its checksum.
    """
    with open(path, "rb") as f:
        f.seek(start)
        pos, k = start, 0
        while (stop is None or pos < stop) and (max_records is None or k < max_records):
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                return
            magic, rid, kind, length, crc = _HEAD.unpack(head)
            if magic != MAGIC or kind not in KIND_NAMES or length > _MAX_PAYLOAD:
                return
            payload = f.read(length)
            if len(payload) < length or zlib.crc32(payload, zlib.crc32(head[4:20])) != crc:
                return
            end = pos + _HEAD.size + length
            if stop is not None and end > stop:
                return
            yield Record(rid, kind, payload, pos, end)
            pos, k = end, k + 1


def scan(path: Path | str) -> tuple[list[int], int]:
    """Offsets of every valid record (index = record id) and the end of the last one (bytes)."""
    offsets, end = [], 0
    for r in read_records(path):
        if r.id != len(offsets):   # ids are consecutive from 0; anything else is not our record
            break
        offsets.append(r.offset)
        end = r.end
    return offsets, end


class SpoolWriter:
    """Appends records to one spool file (one thread); :meth:`sync` makes them durable.

    Opening an existing file keeps its valid records, cuts a torn tail and
    numbers on from the last id.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.offsets: list[int] = []
        self.end = 0
        existing = self.path.is_file() and self.path.stat().st_size > 0
        if existing:
            self.offsets, self.end = scan(self.path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if existing and os.fstat(self._fd).st_size != self.end:
            os.ftruncate(self._fd, self.end)      # the torn tail of a crash

    @property
    def next_id(self) -> int:
        return len(self.offsets)

    def append(self, records: list[tuple[int, bytes]]) -> list[int]:
        """Write ``(kind, payload)`` records; returns their ids. All or none: a failed write is cut back.

        Raises
        ------
        SpoolError
            When the write fails (e.g. ENOSPC); the file then ends where it did before.
        """
        ids, parts, offsets, pos = [], [], [], self.end
        for kind, payload in records:
            rid = self.next_id + len(ids)
            rec = encode(rid, kind, payload)
            ids.append(rid)
            parts.append(rec)
            offsets.append(pos)
            pos += len(rec)
        data = memoryview(b"".join(parts))
        try:
            done = 0
            while done < len(data):
                done += os.write(self._fd, data[done:])
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self.end)
            except OSError:
                pass
            raise SpoolError(exc.errno, f"spool {self.path.name}: {exc.strerror or exc}") from exc
        self.offsets.extend(offsets)
        self.end = pos
        return ids

    def sync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            raise SpoolError(exc.errno, f"spool {self.path.name}: fsync: {exc.strerror or exc}") from exc

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
