"""Import: a rig TOML and a measurement CSV (the spec's formats) → a session of kind ``imported``.

Validation is the physics core's own (:func:`plant.rig.loads_rig`,
:func:`plant.measurement.parse_csv`, :func:`plant.measurement.check_against_rig`),
so a file the dashboard accepts is one ``armlab analyze`` accepts. Errors are
:class:`~plant.errors.RigError` or :class:`~plant.errors.MeasurementError`
naming the key, or the line and column; a value far outside the physical
range is traced back to its line here.

The session row and all its chunks are written in one transaction: an import
either exists completely or not at all.
"""

from __future__ import annotations

import json
import math
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

from plant.errors import MeasurementError, RigError
from plant.measurement import Record, check_against_rig, parse_csv
from plant.rig import Rig, loads_rig, rig_digest
from sessions.store import SessionStore, encode_block

#: Rows per stored chunk for imports (about a second at 1 kHz; imports are read, not raced).
IMPORT_CHUNK_ROWS = 1000
#: bytes: the largest rig or measurement file an import reads (an hour of the arm at 1 kHz is ~150 MB
#: of CSV); a larger file, or an unbounded one (/dev/zero, a pipe), stops here with a message
MAX_IMPORT_BYTES = 256 * 2**20


def read_bounded(path: str | Path, what: str, limit: int = MAX_IMPORT_BYTES) -> bytes:
    """The bytes of ``path``, refusing more than ``limit`` (read in one pass: no ``stat`` trusted).

    Raises RigError (``what == "rig"``) or MeasurementError naming the file and the limit.
    """
    def fail(msg: str):
        if what == "rig":
            return RigError("(file)", str(path), msg)
        return MeasurementError(msg, source=str(path))

    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise fail(f"cannot be read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise fail(f"larger than the import limit of {limit // 2**20} MiB ({limit} bytes); "
                   "split the measurement into shorter files")
    return data


def decode_text(data: bytes | str, what: str, source: str) -> str:
    """UTF-8 text of an upload (a byte-order mark is dropped)."""
    if isinstance(data, str):
        return data.removeprefix("\ufeff")
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        msg = f"not a UTF-8 text file (byte {exc.start + 1}: {data[exc.start:exc.start + 1]!r})"
        if what == "rig":
            raise RigError("(file)", None, msg, source) from None
        raise MeasurementError(msg, source=source) from None


def validate(rig_text: bytes | str, csv_text: bytes | str, *, rig_source: str = "rig.toml",
             csv_source: str = "measurement.csv") -> tuple[Rig, str, Record]:
    """Parse and check both files; return the rig, its text and the record. Raises InputError."""
    rtext = decode_text(rig_text, "rig", rig_source)
    rig = loads_rig(rtext, source=rig_source)
    ctext = decode_text(csv_text, "measurement", csv_source)
    rec = parse_csv(ctext, source=csv_source)
    try:
        check_against_rig(rec, rig, source=csv_source)
    except MeasurementError as exc:
        raise _with_line(exc, rec, ctext, csv_source) from None
    return rig, rtext, rec


def import_measurement(store: SessionStore, rig_text: bytes | str, csv_text: bytes | str, *,
                       user: str | None = None, rig_source: str = "rig.toml",
                       csv_source: str = "measurement.csv", software_version: str | None = None) -> str:
    """Validate, then store the measurement as one imported session; return its id.

    Raises
    ------
    plant.errors.InputError
        (RigError or MeasurementError) naming what is wrong; nothing is stored.
    """
    rig, rtext, rec = validate(rig_text, csv_text, rig_source=rig_source, csv_source=csv_source)
    names = ["t", *rec.columns]
    data = rec.matrix(names)
    started = _started_at(rec.meta)
    if software_version is None:
        from armlab import __version__ as software_version
    meta: dict[str, Any] = {
        "kind": "imported", "rig": rig.name, "rig_kind": rig.kind, "rig_digest": rig_digest(rig),
        "rig_toml": rtext, "user": user, "software_version": software_version,
        "started_at": started, "ended_at": started + timedelta(seconds=rec.duration),
        "end_reason": "imported", "channels": names, "rate_hz": rec.rate if rec.n > 1 else rig.sampling.rate,
        "source": csv_source, "rig_source": rig_source, "csv_meta": dict(rec.meta),
        "imported_at": datetime.now(timezone.utc).isoformat(),
    }
    for k in ("driver", "controller"):
        if rec.meta.get(k):
            meta[k] = rec.meta[k]
    events = _events(rec.meta)
    with store.engine.begin() as conn:
        sid = store.create_session(meta, conn=conn)
        for seq, i in enumerate(range(0, len(data), IMPORT_CHUNK_ROWS)):
            store.write_batch(sid, [encode_block(seq, data[i:i + IMPORT_CHUNK_ROWS])], conn=conn)
        if events:
            store.write_batch(sid, events=events, conn=conn)
    return sid


def _with_line(exc: MeasurementError, rec: Record, text: str, source: str) -> MeasurementError:
    """Add the line to a rig-check error that names a column but no line."""
    if exc.line is not None or exc.column is None:
        return exc
    prefix = ", ".join(p for p in (exc.source, f"column {exc.column!r}") if p) + ": "
    msg = str(exc).removeprefix(prefix)
    lines = text.splitlines()
    header = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#"))
    if exc.column not in rec:            # a missing column: point at the header
        return MeasurementError(msg, line=header + 1, column=exc.column, source=source)
    if "far outside the physical range" not in msg:
        return exc                       # a whole-file property (the rate): no single line
    body = [i + 1 for i in range(header + 1, len(lines))
            if lines[i].strip() and not lines[i].lstrip().startswith("#")]
    k = int(np.argmax(np.abs(rec[exc.column])))   # the sample check_against_rig reported
    return MeasurementError(msg, line=body[k], column=exc.column, source=source)


def _started_at(meta: dict[str, str]) -> datetime:
    v = meta.get("started_at")
    if v:
        try:
            d = datetime.fromisoformat(v.strip().replace("Z", "+00:00"))
            return d if d.tzinfo else d.replace(tzinfo=timezone.utc)
        except ValueError:
            pass
    return datetime.now(timezone.utc)


def _events(meta: dict[str, str]) -> list[tuple]:
    """Events carried by an armlab CSV's ``# events:`` line (JSON), when well formed; else none."""
    try:
        items = json.loads(meta.get("events", "[]"))
    except ValueError:
        return []
    out = []
    if not isinstance(items, list):
        return []
    for e in items:
        if not (isinstance(e, dict) and isinstance(e.get("kind"), str)):
            return []
        t = e.get("t")
        if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t)):
            return []
        out.append((t, e["kind"][:100], e.get("payload")))
    return out
