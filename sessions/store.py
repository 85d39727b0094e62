"""The session store: metadata, events, gaps and chunked samples through SQLAlchemy 2.

One store serves SQLite (a WAL-mode file ``armlab.db`` in the data folder, the
default) and PostgreSQL (when ``ARMLAB_DATABASE_URL`` names one); the code is
SQLAlchemy Core and the same on both. Tables:

``sessions``
    one row per session: id (uuid hex), kind (``live`` | ``imported`` |
    ``replay``), rig name, rig kind, rig digest and the rig TOML as run, driver
    and its options, controller and gains, user, software version, start, end
    and end reason (NULL while recording), the channel names, the rate, the
    sample count and the first/last sample time, and ``meta`` (JSON) for every
    other key given at creation.
``session_chunks``
    (session_id, seq) → t0, t1, n, ncols, codec, crc32, data: a block of n
    ticks of every channel (see :mod:`sessions.chunks`), typically 100 ms.
``session_gaps``
    samples that were never stored: t and cycle of the first and last missing
    sample, how many, and why (``overflow``: storage fell behind;
    ``storage-error``; ``source``: cycles missing in what the recorder was fed).
``session_events``
    timed events (setpoint and gains changes, stops …): t, kind, payload JSON.
``session_analyses``
    analysis results attached later (issue 8).

Times: ``t`` columns are seconds on the session's loop clock; ``started_at``
and friends are stored as naive UTC and returned as ISO 8601 with ``+00:00``.
"""

from __future__ import annotations

import math
import uuid
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import sqlalchemy as sa

from sessions import chunks as codec
from sessions.tables import (ANALYSES, CHILDREN, CHUNKS, EVENTS, GAPS, KINDS, SESSIONS, clean, dumps, gap_row,
                             create_or_upgrade, iso, now, num, rig_kind_of, row_dict, sqlite_pragmas, to_utc)

_COLUMNS = ("kind", "rig", "rig_kind", "rig_digest", "rig_toml", "driver", "driver_options", "controller",
            "gains", "user", "software_version", "started_at", "ended_at", "end_reason", "channels", "rate_hz")
_SUMMARY = [c for c in SESSIONS.c if c.name not in ("rig_toml", "meta")]
_CHUNKS_PER_QUERY = 64  # keyset page: ~6 s of 1 kHz samples, a few MB, per short transaction


class SessionNotFound(KeyError):
    """No session with that id."""

    def __str__(self) -> str:
        return f"no session {self.args[0]!r}"


class SessionStore:
    """Sessions in one database (see the module docstring for the tables).

    Thread-safe: every method takes its own connection from the engine's pool.
    """

    def __init__(self, engine: sa.Engine):
        self.engine = engine
        create_or_upgrade(engine)

    # ------------------------------------------------------------------ opening
    @classmethod
    def from_url(cls, url: str | None, data_dir: Path | str | None = None) -> "SessionStore":
        """Open (and create the tables of) the store at ``url``.

        ``None`` or ``""`` → SQLite file ``data_dir/armlab.db`` in WAL mode.
        ``postgresql://…`` is read as ``postgresql+psycopg://…`` (psycopg 3).
        """
        if not url:
            if data_dir is None:
                raise ValueError("SessionStore.from_url: data_dir is needed when no database URL is given")
            d = Path(data_dir)
            d.mkdir(parents=True, exist_ok=True)
            url = f"sqlite:///{d / 'armlab.db'}"
        u = sa.make_url(url)
        if u.drivername in ("postgresql", "postgres"):
            u = u.set(drivername="postgresql+psycopg")
        kw: dict[str, Any] = {"json_serializer": dumps}
        if u.get_backend_name() == "sqlite":
            engine = sa.create_engine(u, **kw)
            sa.event.listen(engine, "connect", sqlite_pragmas)
        else:
            engine = sa.create_engine(u, pool_pre_ping=True, **kw)
        return cls(engine)

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.engine.dialect.name

    def close(self) -> None:
        self.engine.dispose()

    # ------------------------------------------------------------------ sessions
    def create_session(self, meta: Mapping[str, Any], *, conn: sa.Connection | None = None) -> str:
        """Create a session and return its id (32 hex digits).

        ``meta`` keys with a column (rig, rig_toml, rig_digest, kind, driver,
        driver_options, controller, gains, user, software_version, started_at,
        channels, rate_hz …) go there; every other key is kept in ``meta``.
        ``kind`` defaults to ``live``; ``started_at`` (ISO text or datetime,
        UTC when naive) to now.
        """
        row: dict[str, Any] = {k: meta[k] for k in _COLUMNS if k in meta}
        extra = {k: v for k, v in meta.items() if k not in _COLUMNS and k != "id"}
        row["kind"] = row.get("kind") or "live"
        if row["kind"] not in KINDS:
            raise ValueError(f"kind = {row['kind']!r}: must be one of {', '.join(KINDS)}")
        row["started_at"] = to_utc(row.get("started_at")) if row.get("started_at") else now()
        if row.get("ended_at"):
            row["ended_at"] = to_utc(row["ended_at"])
        if "rig_kind" not in row and row.get("rig_toml"):
            row["rig_kind"] = rig_kind_of(row["rig_toml"])
        if row.get("channels") is not None:
            row["channels"] = [str(c) for c in row["channels"]]
        for k in ("driver_options", "gains"):
            if k in row:
                row[k] = clean(row[k])
        row.update(id=uuid.uuid4().hex, meta=clean(extra), n_samples=0, nonfinite=[])
        if conn is None:
            with self.engine.begin() as c:
                c.execute(SESSIONS.insert().values(**row))
        else:
            conn.execute(SESSIONS.insert().values(**row))
        return row["id"]

    def set_channels(self, session_id: str, channels: list[str], rate_hz: float) -> None:
        """Fix the session's channel names and rate (once; a different set is an error)."""
        channels = [str(c) for c in channels]
        with self.engine.begin() as c:
            cur = c.execute(sa.select(SESSIONS.c.channels).where(SESSIONS.c.id == session_id)).first()
            if cur is None:
                raise SessionNotFound(session_id)
            if cur.channels and list(cur.channels) != channels:
                raise ValueError(f"session {session_id}: channels already set to {cur.channels}")
            c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id)
                      .values(channels=channels, rate_hz=float(rate_hz)))

    def close_session(self, session_id: str, end_reason: str, ended_at: datetime | str | None = None) -> None:
        """Record the end (now unless given) and why (``stopped``, ``estop``, ``driver-timeout`` …)."""
        with self.engine.begin() as c:
            r = c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(
                end_reason=str(end_reason), ended_at=to_utc(ended_at) if ended_at else now()))
            if r.rowcount == 0:
                raise SessionNotFound(session_id)

    def mark_unfinished_crashed(self) -> list[str]:
        """Close every session still without an end reason as ``crashed``; return their ids.

        Run once at server start-up, before any recording starts: a session
        left open then belongs to a process that died. Its end time is the
        start plus its last stored sample time.
        """
        with self.engine.begin() as c:
            rows = c.execute(sa.select(SESSIONS.c.id, SESSIONS.c.started_at, SESSIONS.c.t_last)
                             .where(SESSIONS.c.end_reason.is_(None))).all()
            for r in rows:
                end = r.started_at + timedelta(seconds=max(0.0, r.t_last or 0.0))
                c.execute(SESSIONS.update().where(SESSIONS.c.id == r.id, SESSIONS.c.end_reason.is_(None))
                          .values(end_reason="crashed", ended_at=end))
        return [r.id for r in rows]

    def get_session(self, session_id: str) -> dict[str, Any]:
        """Everything about one session except its samples and events.

        Returns the columns of ``sessions`` (dates as ISO text), ``duration``
        (s), ``gaps`` (list of dicts), ``samples_lost`` and ``analyses``.
        """
        with self.engine.connect() as c:
            r = c.execute(sa.select(SESSIONS).where(SESSIONS.c.id == session_id)).first()
            if r is None:
                raise SessionNotFound(session_id)
            out = row_dict(r)
            out["gaps"] = [dict(g._mapping) for g in c.execute(
                sa.select(GAPS.c.t_from, GAPS.c.t_to, GAPS.c.cycle_from, GAPS.c.cycle_to, GAPS.c.samples_lost,
                          GAPS.c.reason).where(GAPS.c.session_id == session_id).order_by(GAPS.c.id))]
            out["samples_lost"] = int(sum(g["samples_lost"] for g in out["gaps"]))
            out["analyses"] = [{"id": a.id, "created_at": iso(a.created_at), "result": a.result} for a in c.execute(
                sa.select(ANALYSES).where(ANALYSES.c.session_id == session_id).order_by(ANALYSES.c.id))]
        return out

    def list_sessions(self, rig: str | None = None, kind: str | None = None,
                      since: datetime | str | None = None, until: datetime | str | None = None,
                      limit: int = 50, offset: int = 0) -> tuple[list[dict[str, Any]], int]:
        """Sessions newest first, filtered by rig name, kind and start time (``since <= started_at < until``).

        Returns ``(items, total)``: one page of summaries (no rig TOML) and the
        number of sessions matching the filter.
        """
        cond = []
        if rig:
            cond.append(SESSIONS.c.rig == rig)
        if kind:
            cond.append(SESSIONS.c.kind == kind)
        if since:
            cond.append(SESSIONS.c.started_at >= to_utc(since))
        if until:
            cond.append(SESSIONS.c.started_at < to_utc(until))
        where = sa.and_(sa.true(), *cond)
        with self.engine.connect() as c:
            total = c.execute(sa.select(sa.func.count()).select_from(SESSIONS).where(where)).scalar_one()
            rows = c.execute(sa.select(*_SUMMARY).where(where)
                             .order_by(SESSIONS.c.started_at.desc(), SESSIONS.c.id)
                             .limit(max(0, int(limit))).offset(max(0, int(offset)))).all()
        return [row_dict(r) for r in rows], int(total)

    def find_ids(self, prefix: str, limit: int = 10) -> list[str]:
        """Ids starting with ``prefix`` (hex digits only), for the CLI's short ids."""
        p = prefix.strip().lower()
        if not p or any(ch not in "0123456789abcdef" for ch in p):
            return []
        with self.engine.connect() as c:
            return list(c.execute(sa.select(SESSIONS.c.id).where(SESSIONS.c.id.startswith(p))
                                  .order_by(SESSIONS.c.id).limit(limit)).scalars())

    def delete_session(self, session_id: str) -> None:
        """Delete a session with its samples, gaps, events and analyses (one transaction)."""
        with self.engine.begin() as c:
            for t in CHILDREN:
                c.execute(t.delete().where(t.c.session_id == session_id))
            if c.execute(SESSIONS.delete().where(SESSIONS.c.id == session_id)).rowcount == 0:
                raise SessionNotFound(session_id)

    # ------------------------------------------------------------------ events, gaps, analyses
    def add_event(self, session_id: str, t: float | None, kind: str, payload: Any = None) -> None:
        """A timed event (t in s on the session clock), e.g. ``("setpoint", {"theta": 1.0})``."""
        with self.engine.begin() as c:
            self._require(c, session_id)
            c.execute(EVENTS.insert().values(session_id=session_id, t=num(t), kind=str(kind),
                                             payload=clean(payload)))

    def events(self, session_id: str) -> list[dict[str, Any]]:
        """Events in the order they were recorded: dicts with t, kind, payload."""
        with self.engine.connect() as c:
            self._require(c, session_id)
            rows = c.execute(sa.select(EVENTS.c.t, EVENTS.c.kind, EVENTS.c.payload)
                             .where(EVENTS.c.session_id == session_id).order_by(EVENTS.c.id)).all()
        return [dict(r._mapping) for r in rows]

    def add_gap(self, session_id: str, gap: Mapping[str, Any]) -> None:
        """Record samples that were never stored (keys as in ``session_gaps``)."""
        with self.engine.begin() as c:
            self._require(c, session_id)
            c.execute(GAPS.insert().values(**gap_row(session_id, gap)))

    def attach_analysis(self, session_id: str, result: Mapping[str, Any]) -> int:
        """Attach an analysis result (JSON-able dict); returns its id."""
        with self.engine.begin() as c:
            self._require(c, session_id)
            r = c.execute(ANALYSES.insert().values(session_id=session_id, created_at=now(),
                                                   result=clean(dict(result))))
            return int(r.inserted_primary_key[0])

    # ------------------------------------------------------------------ samples
    def write_batch(self, session_id: str, blocks: list[tuple[int, np.ndarray, bytes, int, str]] = (),
                    gaps: list[Mapping[str, Any]] = (), events: list[tuple] = (),
                    *, conn: sa.Connection | None = None) -> None:
        """Append encoded chunks, gaps and events in one transaction.

        ``blocks`` items: ``(seq, block (n, C), data, crc, codec)`` as made by
        :func:`encode_block`. The session's sample count and time span move
        with them, so a reader never sees chunks the count does not include.
        """
        if conn is None:
            with self.engine.begin() as c:
                return _write_batch(c, session_id, blocks, gaps, events)
        return _write_batch(conn, session_id, blocks, gaps, events)

    def channels(self, session_id: str) -> list[str]:
        with self.engine.connect() as c:
            r = c.execute(sa.select(SESSIONS.c.channels).where(SESSIONS.c.id == session_id)).first()
        if r is None:
            raise SessionNotFound(session_id)
        return list(r.channels or [])

    def iter_chunks(self, session_id: str, t0: float | None = None, t1: float | None = None
                    ) -> Iterator[np.ndarray]:
        """The samples as (n_i, C) blocks in time order, trimmed to ``t0 <= t <= t1``.

        Pages through the chunks by sequence number in short transactions, so
        memory stays constant and a long download never holds a database
        snapshot open (nor blocks SQLite's checkpoints).

        Raises
        ------
        sessions.chunks.CorruptChunk
            When a stored chunk fails its checksum.
        """
        last = -1
        while True:
            q = (sa.select(CHUNKS.c.seq, CHUNKS.c.n, CHUNKS.c.ncols, CHUNKS.c.codec, CHUNKS.c.crc32,
                           CHUNKS.c.data)
                 .where(CHUNKS.c.session_id == session_id, CHUNKS.c.seq > last)
                 .order_by(CHUNKS.c.seq).limit(_CHUNKS_PER_QUERY))
            if t0 is not None:
                q = q.where(CHUNKS.c.t1 >= t0)
            if t1 is not None:
                q = q.where(CHUNKS.c.t0 <= t1)
            with self.engine.connect() as c:
                rows = c.execute(q).all()
            if not rows:
                return
            for r in rows:
                try:
                    b = codec.decode(r.data, r.n, r.ncols, r.codec, r.crc32)
                except codec.CorruptChunk as exc:
                    raise codec.CorruptChunk(f"session {session_id}, chunk {r.seq}: {exc}") from None
                if t0 is not None or t1 is not None:
                    keep = np.ones(len(b), bool)
                    if t0 is not None:
                        keep &= b[:, 0] >= t0
                    if t1 is not None:
                        keep &= b[:, 0] <= t1
                    b = b[keep]
                if len(b):
                    yield b
            last, full = rows[-1].seq, len(rows) == _CHUNKS_PER_QUERY
            del rows, r      # one page in memory at a time, not two while the next is fetched
            if not full:
                return

    def iter_blocks(self, session_id: str, rows: int = 65536, t0: float | None = None,
                    t1: float | None = None) -> Iterator[np.ndarray]:
        """Like :meth:`iter_chunks` but regrouped into blocks of ``rows`` samples (the last shorter)."""
        parts: list[np.ndarray] = []
        have = 0
        for b in self.iter_chunks(session_id, t0, t1):
            parts.append(b)
            have += len(b)
            while have >= rows:
                cat = np.concatenate(parts) if len(parts) > 1 else parts[0]
                yield cat[:rows]
                rest = cat[rows:]
                parts, have = ([rest] if len(rest) else []), len(rest)
        if have:
            yield np.concatenate(parts) if len(parts) > 1 else parts[0]

    def read_samples(self, session_id: str, t0: float | None = None, t1: float | None = None
                     ) -> tuple[list[str], np.ndarray]:
        """All samples (or those with ``t0 <= t <= t1``): channel names and an (n, C) array."""
        names = self.channels(session_id)
        blocks = list(self.iter_chunks(session_id, t0, t1))
        data = np.concatenate(blocks) if blocks else np.empty((0, len(names)))
        return names, data

    def verify(self, session_id: str) -> dict[str, int]:
        """Decode every chunk; check checksums, shapes, order and the sample count.

        Returns counts (chunks, samples); raises CorruptChunk on the first problem.
        """
        info = self.get_session(session_id)
        ncols = len(info["channels"] or [])
        n_chunks = n = 0
        t_prev = -math.inf
        for b in self.iter_chunks(session_id):
            if b.shape[1] != ncols:
                raise codec.CorruptChunk(f"chunk {n_chunks}: {b.shape[1]} channels, session has {ncols}")
            if not (b[0, 0] > t_prev and np.all(np.diff(b[:, 0]) > 0)):
                raise codec.CorruptChunk(f"chunk {n_chunks}: time not increasing")
            t_prev = b[-1, 0]
            n_chunks += 1
            n += len(b)
        if n != info["n_samples"]:
            raise codec.CorruptChunk(f"{n} samples in chunks, the session row counts {info['n_samples']}")
        return {"chunks": n_chunks, "samples": n}

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _require(c: sa.Connection, session_id: str) -> None:
        if c.execute(sa.select(SESSIONS.c.id).where(SESSIONS.c.id == session_id)).first() is None:
            raise SessionNotFound(session_id)


def encode_block(seq: int, block: np.ndarray, cod: str = codec.DEFAULT_CODEC
                 ) -> tuple[int, np.ndarray, bytes, int, str]:
    """Encode one block for :meth:`SessionStore.write_batch` (outside any transaction)."""
    data, crc = codec.encode(block, cod)
    return seq, block, data, crc, cod


def _write_batch(conn: sa.Connection, session_id: str, blocks, gaps, events) -> None:
    if blocks:
        conn.execute(CHUNKS.insert(), [
            {"session_id": session_id, "seq": seq, "t0": float(b[0, 0]), "t1": float(b[-1, 0]),
             "n": b.shape[0], "ncols": b.shape[1], "codec": cod, "crc32": crc, "data": data}
            for seq, b, data, crc, cod in blocks])
        n = sum(b[1].shape[0] for b in blocks)
        t_first = float(blocks[0][1][0, 0])
        t_last = float(blocks[-1][1][-1, 0])
        conn.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(
            n_samples=SESSIONS.c.n_samples + n,
            t_first=sa.func.coalesce(SESSIONS.c.t_first, t_first),
            t_last=t_last))
        bad = np.zeros(blocks[0][1].shape[1], bool)
        for b in blocks:
            bad |= ~np.isfinite(b[1]).all(axis=0)
        if bad.any():   # kept up to date here so a CSV download knows its columns without a pass
            cur = conn.execute(sa.select(SESSIONS.c.channels, SESSIONS.c.nonfinite)
                               .where(SESSIONS.c.id == session_id)).one()
            names = list(cur.channels or [])
            if len(names) == len(bad):
                merged = [c for i, c in enumerate(names) if bad[i] or c in (cur.nonfinite or [])]
                if merged != (cur.nonfinite or []):
                    conn.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(nonfinite=merged))
    if gaps:
        conn.execute(GAPS.insert(), [gap_row(session_id, g) for g in gaps])
    if events:
        conn.execute(EVENTS.insert(), [{"session_id": session_id, "t": num(t), "kind": str(k),
                                        "payload": clean(p)} for t, k, p in events])
