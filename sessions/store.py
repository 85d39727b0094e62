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

Availability: a database that cannot be reached, or whose tables are gone
(a dropped and recreated database), makes every method raise
:class:`StoreUnavailable` with the reason, at once while it lasts; a thread
then retries every ``retry_seconds``, checks and creates or migrates the
schema (:mod:`sessions.migrations`) and, once that succeeds, the store is
available again, recorders drain their spools (:mod:`sessions.spool`) and
spool files left by a crash are recovered. :meth:`SessionStore.health` tells
the state (``/api/status``'s ``store`` part).

Times: ``t`` columns are seconds on the session's loop clock; ``started_at``
and friends are stored as naive UTC and returned as ISO 8601 with ``+00:00``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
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
_SNAPSHOT = [c for c in SESSIONS.c if c.name in ("id", "meta", *_COLUMNS)]   # what a spool's META record holds

log = logging.getLogger(__name__)


class StoreUnavailable(RuntimeError):
    """The database cannot be reached or its tables are missing; ``reason`` says which (one line)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class SpoolRewind(Exception):
    """The store holds fewer of a spool's records than the drainer assumed: resume after record ``mark``."""

    def __init__(self, mark: int):
        super().__init__(mark)
        self.mark = mark


def unavailable_reason(exc: BaseException) -> str | None:
    """Why ``exc`` means the store is unavailable (one line), or None for an ordinary error.

    Unavailable: a connection that failed or was cut (PostgreSQL SQLSTATE
    class 08, 57P0x operator intervention such as a forced ``DROP DATABASE``,
    3D000 no such database, or a connection error without a state), and
    missing tables or columns (42P01, 42703; SQLite "no such table"). A busy
    SQLite file ("database is locked"), a lock timeout or a constraint
    violation is not: the caller retries or reports it.
    """
    if not isinstance(exc, sa.exc.DBAPIError):
        return None
    orig = exc.orig
    first = (str(orig).strip().splitlines() or [type(orig).__name__])[0]
    if exc.connection_invalidated:
        return f"connection lost: {first}"
    state = getattr(orig, "sqlstate", None)
    name = type(orig).__module__ + "." + type(orig).__name__
    if name.startswith("psycopg"):
        if state in ("42P01", "42703"):
            return f"schema missing: {first}"
        if state is None and isinstance(exc, (sa.exc.OperationalError, sa.exc.InterfaceError)):
            return f"cannot connect: {first}"
        if state and (state[:2] == "08" or state[:3] == "57P" or state == "3D000"):
            return f"cannot connect: {first}"
        return None
    low = first.lower()
    if "no such table" in low or "no such column" in low:
        return f"schema missing: {first}"
    if "unable to open database" in low or "disk i/o error" in low:
        return f"cannot open: {first}"
    return None


class SessionNotFound(KeyError):
    """No session with that id."""

    def __str__(self) -> str:
        return f"no session {self.args[0]!r}"


class SessionStore:
    """Sessions in one database (see the module docstring for the tables).

    Thread-safe: every method takes its own connection from the engine's pool.

    Parameters
    ----------
    engine : the database
    spool_dir : where recorders keep their spool files (default: none; a
        Recorder then needs its own); :meth:`from_url` uses ``data_dir/spool``
    retry_seconds : while unavailable, how often to try the database again, s
    allow_unavailable : open even when the database cannot be reached now
        (the server: it records into spools and shows why); else that raises
        :class:`StoreUnavailable`
    """

    def __init__(self, engine: sa.Engine, spool_dir: Path | str | None = None, *, retry_seconds: float = 1.0,
                 allow_unavailable: bool = False):
        self.engine = engine
        self.spool_dir = Path(spool_dir) if spool_dir is not None else None
        self.retry_seconds = float(retry_seconds)
        self._lock = threading.Lock()
        self._ok, self._reason, self._since = True, None, now()
        self._available = threading.Event()
        self._available.set()
        self._closed = threading.Event()
        self._retry: threading.Thread | None = None
        self._recorders: set[Any] = set()     # live recorders: their spools are not orphans
        self._startup_due = False             # mark_unfinished_crashed wanted while unavailable
        try:
            self.migrate()
        except sa.exc.DBAPIError as exc:
            reason = unavailable_reason(exc)
            if reason is None:
                engine.dispose()
                raise
            if not allow_unavailable:
                engine.dispose()
                raise StoreUnavailable(reason) from exc
            self._set_down(reason)

    # ------------------------------------------------------------------ opening
    @classmethod
    def from_url(cls, url: str | None, data_dir: Path | str | None = None, **kw: Any) -> "SessionStore":
        """Open (and create or migrate the tables of) the store at ``url``.

        ``None`` or ``""`` → SQLite file ``data_dir/armlab.db`` in WAL mode.
        ``postgresql://…`` is read as ``postgresql+psycopg://…`` (psycopg 3).
        Recorders spool to ``data_dir/spool``. Keywords go to the constructor.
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
        kw_engine: dict[str, Any] = {"json_serializer": dumps}
        if u.get_backend_name() == "sqlite":
            engine = sa.create_engine(u, **kw_engine)
            sa.event.listen(engine, "connect", sqlite_pragmas)
        else:
            # a connection attempt to a host that is gone fails within seconds, not the OS's minutes
            engine = sa.create_engine(u, pool_pre_ping=True, connect_args={"connect_timeout": 5}, **kw_engine)
        kw.setdefault("spool_dir", Path(data_dir) / "spool" if data_dir is not None else None)
        return cls(engine, **kw)

    @property
    def url(self) -> str:
        """The database URL, password included: what another process passes to :meth:`from_url` to open
        this store (never shown to a client)."""
        return self.engine.url.render_as_string(hide_password=False)

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.engine.dialect.name

    def close(self) -> None:
        self._closed.set()
        self._available.set()     # nobody waits for a closed store
        if self._retry is not None:
            self._retry.join(10)
        self.engine.dispose()

    # ------------------------------------------------------------------ availability
    @property
    def available(self) -> bool:
        return self._ok

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def health(self) -> dict[str, Any]:
        """``ok``, ``backend``, ``reason`` (None while ok), ``since`` (ISO: when this state began) and
        ``spooled_chunks`` (chunks in live recorders' spools not yet in the store)."""
        with self._lock:
            ok, reason, since = self._ok, self._reason, self._since
            recs = list(self._recorders)
        spooled = sum(r.stats.spooled_chunks for r in recs)
        return {"ok": ok, "backend": self.backend, "reason": reason, "since": iso(since), "spooled_chunks": spooled}

    def wait_available(self, timeout: float | None = None) -> bool:
        """Block until the store is available (or closed); False on timeout."""
        return self._available.wait(timeout)

    def migrate(self) -> None:
        """Check and create or migrate the schema to the newest revision (race-free across hosts)."""
        create_or_upgrade(self.engine)

    def register_recorder(self, rec: Any) -> None:
        with self._lock:
            self._recorders.add(rec)

    def unregister_recorder(self, rec: Any) -> None:
        with self._lock:
            self._recorders.discard(rec)

    def _set_down(self, reason: str) -> None:
        with self._lock:
            if self._closed.is_set():
                return
            if self._ok:
                log.warning("session store (%s) unavailable: %s", self.backend, reason)
                self._ok, self._since = False, now()
                self._available.clear()
            self._reason = reason
            if self._retry is None or not self._retry.is_alive():
                self._retry = threading.Thread(target=self._reconnect, name="store-reconnect", daemon=True)
                self._retry.start()

    def _reconnect(self) -> None:
        while not self._closed.wait(self.retry_seconds):
            try:
                self.engine.dispose()        # pooled connections to a dropped database are dead
                self.migrate()
            except Exception as exc:   # any failure: still down, say why and try again
                reason = unavailable_reason(exc) or f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                with self._lock:
                    self._reason = reason
                continue
            with self._lock:
                self._ok, self._reason, self._since = True, None, now()
            log.warning("session store (%s) available again; schema checked", self.backend)
            self._available.set()
            if self._startup_due:
                try:
                    crashed = self.mark_unfinished_crashed()
                    if crashed:
                        log.warning("%d session(s) left open by a previous run marked 'crashed'", len(crashed))
                except Exception:
                    log.exception("start-up recovery after the store returned failed")
            return

    def _guard_error(self, exc: sa.exc.DBAPIError) -> None:
        reason = unavailable_reason(exc)
        if reason is not None:
            self._set_down(reason)
            raise StoreUnavailable(reason) from exc

    def _check(self) -> None:
        if self._closed.is_set():
            raise StoreUnavailable("the store is closed")
        if not self._ok:
            raise StoreUnavailable(self._reason or "unavailable")

    @contextlib.contextmanager
    def _begin(self) -> Iterator[sa.Connection]:
        """A transaction; StoreUnavailable (and the retry thread) when the database is gone."""
        self._check()
        try:
            with self.engine.begin() as c:
                yield c
        except sa.exc.DBAPIError as exc:
            self._guard_error(exc)
            raise

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sa.Connection]:
        self._check()
        try:
            with self.engine.connect() as c:
                yield c
        except sa.exc.DBAPIError as exc:
            self._guard_error(exc)
            raise

    # ------------------------------------------------------------------ sessions
    def create_session(self, meta: Mapping[str, Any], *, conn: sa.Connection | None = None) -> str:
        """Create a session and return its id (32 hex digits).

        ``meta`` keys with a column (rig, rig_toml, rig_digest, kind, driver,
        driver_options, controller, gains, user, software_version, started_at,
        channels, rate_hz …) go there; every other key is kept in ``meta``.
        ``kind`` defaults to ``live``; ``started_at`` (ISO text or datetime,
        UTC when naive) to now.
        """
        row = self._session_row(meta, uuid.uuid4().hex)
        if conn is None:
            with self._begin() as c:
                c.execute(SESSIONS.insert().values(**row))
        else:
            conn.execute(SESSIONS.insert().values(**row))
        return row["id"]

    @staticmethod
    def _session_row(meta: Mapping[str, Any], session_id: str) -> dict[str, Any]:
        row: dict[str, Any] = {k: meta[k] for k in _COLUMNS if k in meta}
        extra = {k: v for k, v in meta.items() if k not in _COLUMNS and k != "id"}
        if isinstance(meta.get("meta"), Mapping) and set(meta) <= {"id", "meta", *_COLUMNS}:
            extra = dict(meta["meta"])           # a snapshot (session_snapshot): its meta as it was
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
        row.update(id=session_id, meta=clean(extra), n_samples=0, nonfinite=[])
        return row

    def set_channels(self, session_id: str, channels: list[str], rate_hz: float) -> None:
        """Fix the session's channel names and rate (once; a different set is an error)."""
        channels = [str(c) for c in channels]
        with self._begin() as c:
            cur = c.execute(sa.select(SESSIONS.c.channels).where(SESSIONS.c.id == session_id)).first()
            if cur is None:
                raise SessionNotFound(session_id)
            if cur.channels and list(cur.channels) != channels:
                raise ValueError(f"session {session_id}: channels already set to {cur.channels}")
            c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id)
                      .values(channels=channels, rate_hz=float(rate_hz)))

    def close_session(self, session_id: str, end_reason: str, ended_at: datetime | str | None = None) -> None:
        """Record the end (now unless given) and why (``stopped``, ``estop``, ``driver-timeout`` …)."""
        with self._begin() as c:
            r = c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(
                end_reason=str(end_reason), ended_at=to_utc(ended_at) if ended_at else now()))
            if r.rowcount == 0:
                raise SessionNotFound(session_id)

    def mark_unfinished_crashed(self) -> list[str]:
        """Recover spool files left by a crash, then close every session still without an end reason
        (except those this process records) as ``crashed``; return their ids.

        Run once at server start-up, before any recording starts: a session
        left open then belongs to a process that died. What its recorder had
        spooled (:meth:`recover_spools`) is stored first; its end time is the
        start plus its last stored sample time. While the store is unavailable
        this raises :class:`StoreUnavailable` and is done again when it returns.
        """
        self._startup_due = True
        self.recover_spools()
        with self._lock:
            live = {r.session_id for r in self._recorders}
        with self._begin() as c:
            rows = c.execute(sa.select(SESSIONS.c.id, SESSIONS.c.started_at, SESSIONS.c.t_last)
                             .where(SESSIONS.c.end_reason.is_(None))).all()
            rows = [r for r in rows if r.id not in live]
            for r in rows:
                end = r.started_at + timedelta(seconds=max(0.0, r.t_last or 0.0))
                c.execute(SESSIONS.update().where(SESSIONS.c.id == r.id, SESSIONS.c.end_reason.is_(None))
                          .values(end_reason="crashed", ended_at=end))
        self._startup_due = False
        return [r.id for r in rows]

    # ------------------------------------------------------------------ spools (sessions.spool)
    def session_snapshot(self, session_id: str) -> dict[str, Any]:
        """The session row as created (JSON-able): what a spool's META record holds to recreate it."""
        with self._connect() as c:
            r = c.execute(sa.select(*_SNAPSHOT).where(SESSIONS.c.id == session_id)).first()
        if r is None:
            raise SessionNotFound(session_id)
        out = dict(r._mapping)
        for k in ("started_at", "ended_at"):
            out[k] = iso(out[k])
        return clean(out)

    def apply_spool(self, session_id: str, records: list, meta: Mapping[str, Any] | None = None,
                    codec_name: str = codec.DEFAULT_CODEC) -> int:
        """Store spool records (:class:`sessions.spool.Record`, consecutive ids) in one transaction, exactly once.

        The session's ``spool_mark`` (the last record id it holds) moves with
        them; records at or below it are skipped, and a missing session row
        (the database was dropped and recreated) is recreated from ``meta``
        (a META record's row) so the spool refills it from record 0.

        Returns the new mark. Raises :class:`SpoolRewind` when the first
        record is beyond ``mark + 1`` (the store lost records the caller
        thought it had: resume from the mark).
        """
        from sessions import spool as sp

        blocks, gaps, events, channels, close = [], [], [], None, None
        with self._begin() as c:
            # a write first: it takes SQLite's write lock (a read first could not be upgraded under WAL
            # once another writer committed) and PostgreSQL's row lock for the rest of the transaction
            hit = c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id)
                            .values(spool_mark=sa.func.coalesce(SESSIONS.c.spool_mark, -1))).rowcount
            if hit == 0:
                row = self._session_row(meta or {"kind": "live"}, session_id)
                c.execute(SESSIONS.insert().values(**row, spool_mark=-1))
                log.warning("session %s: its row was missing (database recreated?); refilled from the spool",
                            session_id)
            mark = c.execute(sa.select(SESSIONS.c.spool_mark).where(SESSIONS.c.id == session_id)).scalar_one()
            if records and records[0].id > mark + 1:
                raise SpoolRewind(mark)
            todo = [r for r in records if r.id > mark]
            if not todo:
                return mark
            for r in todo:
                if r.kind == sp.CHUNK:
                    first, block = r.chunk()
                    blocks.append(encode_block(first, block, codec_name))
                elif r.kind == sp.GAP:
                    gaps.append(r.json())
                elif r.kind == sp.EVENT:
                    t, kind, payload = r.json()
                    events.append((t, kind, payload))
                elif r.kind == sp.CHANNELS:
                    channels = r.json()
                elif r.kind == sp.CLOSE:
                    close = r.json()
            if channels is not None:
                c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id)
                          .values(channels=[str(x) for x in channels["channels"]], rate_hz=float(channels["rate_hz"])))
            _write_batch(c, session_id, blocks, gaps, events)
            if close is not None:
                c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(
                    end_reason=str(close["end_reason"]),
                    ended_at=to_utc(close["ended_at"]) if close.get("ended_at") else now()))
            c.execute(SESSIONS.update().where(SESSIONS.c.id == session_id).values(spool_mark=todo[-1].id))
        return todo[-1].id

    def recover_spools(self) -> dict[str, int]:
        """Store what spool files of dead recorders (a crash, a store that was down at the end) hold.

        Each file's valid records are applied after the session's mark (a torn
        tail is cut); the file is deleted once its records are stored. Files
        of recorders alive in this process are left alone. Returns
        session id → samples recovered.
        """
        from sessions import spool as sp

        if self.spool_dir is None or not self.spool_dir.is_dir():
            return {}
        with self._lock:
            live = {r.session_id for r in self._recorders}
        out: dict[str, int] = {}
        for path in sorted(self.spool_dir.glob(f"*{sp.SUFFIX}")):
            sid = path.name[:-len(sp.SUFFIX)]
            if sid in live:
                continue
            records, meta, n = [], None, 0
            for r in sp.read_records(path):
                if r.id != len(records):
                    break
                records.append(r)
                if r.kind == sp.META and meta is None:
                    meta = r.json()
            mark = self.apply_spool(sid, [], meta)      # what the store holds already (recreating the row)
            while records and mark < records[-1].id:
                # one transaction per page: a long spool does not hold the database for its whole length
                page = records[mark + 1:mark + 1 + _CHUNKS_PER_QUERY]
                try:
                    new = self.apply_spool(sid, page, meta)
                except SpoolRewind as rw:
                    mark = rw.mark
                    continue
                n += sum(r.chunk()[1].shape[0] for r in page if r.kind == sp.CHUNK and r.id > mark)
                mark = new
            path.unlink()
            out[sid] = n
            if records:
                log.warning("session %s: %d records (%d samples) recovered from its spool", sid, len(records), n)
        return out

    def get_session(self, session_id: str) -> dict[str, Any]:
        """Everything about one session except its samples and events.

        Returns the columns of ``sessions`` (dates as ISO text), ``duration``
        (s), ``gaps`` (list of dicts), the integrity summary of
        :func:`integrity` (``samples_lost``, ``n_gaps``, ``lost_by_reason``)
        and ``analyses``.
        """
        with self._connect() as c:
            r = c.execute(sa.select(SESSIONS).where(SESSIONS.c.id == session_id)).first()
            if r is None:
                raise SessionNotFound(session_id)
            out = row_dict(r)
            out["gaps"] = [dict(g._mapping) for g in c.execute(
                sa.select(GAPS.c.t_from, GAPS.c.t_to, GAPS.c.cycle_from, GAPS.c.cycle_to, GAPS.c.samples_lost,
                          GAPS.c.reason).where(GAPS.c.session_id == session_id).order_by(GAPS.c.id))]
            out.update(integrity([(g["reason"], 1, g["samples_lost"]) for g in out["gaps"]]))
            out["analyses"] = [{"id": a.id, "created_at": iso(a.created_at), "result": a.result} for a in c.execute(
                sa.select(ANALYSES).where(ANALYSES.c.session_id == session_id).order_by(ANALYSES.c.id))]
        return out

    def list_sessions(self, rig: str | None = None, kind: str | None = None,
                      since: datetime | str | None = None, until: datetime | str | None = None,
                      limit: int = 50, offset: int = 0) -> tuple[list[dict[str, Any]], int]:
        """Sessions newest first, filtered by rig name, kind and start time (``since <= started_at < until``).

        Returns ``(items, total)``: one page of summaries (no rig TOML, with
        the integrity summary of :func:`integrity`) and the number of
        sessions matching the filter.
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
        with self._connect() as c:
            total = c.execute(sa.select(sa.func.count()).select_from(SESSIONS).where(where)).scalar_one()
            rows = c.execute(sa.select(*_SUMMARY).where(where)
                             .order_by(SESSIONS.c.started_at.desc(), SESSIONS.c.id)
                             .limit(max(0, int(limit))).offset(max(0, int(offset)))).all()
            lost: dict[str, list] = {r.id: [] for r in rows}
            if rows:
                for g in c.execute(sa.select(GAPS.c.session_id, GAPS.c.reason, sa.func.count(),
                                             sa.func.sum(GAPS.c.samples_lost))
                                   .where(GAPS.c.session_id.in_(list(lost)))
                                   .group_by(GAPS.c.session_id, GAPS.c.reason)):
                    lost[g[0]].append((g[1], g[2], g[3]))
        return [{**row_dict(r), **integrity(lost[r.id])} for r in rows], int(total)

    def find_ids(self, prefix: str, limit: int = 10) -> list[str]:
        """Ids starting with ``prefix`` (hex digits only), for the CLI's short ids."""
        p = prefix.strip().lower()
        if not p or any(ch not in "0123456789abcdef" for ch in p):
            return []
        with self._connect() as c:
            return list(c.execute(sa.select(SESSIONS.c.id).where(SESSIONS.c.id.startswith(p))
                                  .order_by(SESSIONS.c.id).limit(limit)).scalars())

    def delete_session(self, session_id: str) -> None:
        """Delete a session with its samples, gaps, events and analyses (one transaction)."""
        with self._begin() as c:
            for t in CHILDREN:
                c.execute(t.delete().where(t.c.session_id == session_id))
            if c.execute(SESSIONS.delete().where(SESSIONS.c.id == session_id)).rowcount == 0:
                raise SessionNotFound(session_id)

    # ------------------------------------------------------------------ events, gaps, analyses
    def add_event(self, session_id: str, t: float | None, kind: str, payload: Any = None) -> None:
        """A timed event (t in s on the session clock), e.g. ``("setpoint", {"theta": 1.0})``."""
        with self._begin() as c:
            self._require(c, session_id)
            c.execute(EVENTS.insert().values(session_id=session_id, t=num(t), kind=str(kind),
                                             payload=clean(payload)))

    def events(self, session_id: str) -> list[dict[str, Any]]:
        """Events in the order they were recorded: dicts with t, kind, payload."""
        with self._connect() as c:
            self._require(c, session_id)
            rows = c.execute(sa.select(EVENTS.c.t, EVENTS.c.kind, EVENTS.c.payload)
                             .where(EVENTS.c.session_id == session_id).order_by(EVENTS.c.id)).all()
        return [dict(r._mapping) for r in rows]

    def add_gap(self, session_id: str, gap: Mapping[str, Any]) -> None:
        """Record samples that were never stored (keys as in ``session_gaps``)."""
        with self._begin() as c:
            self._require(c, session_id)
            c.execute(GAPS.insert().values(**gap_row(session_id, gap)))

    def attach_analysis(self, session_id: str, result: Mapping[str, Any]) -> int:
        """Attach an analysis result (JSON-able dict); returns its id."""
        with self._begin() as c:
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
            with self._begin() as c:
                return _write_batch(c, session_id, blocks, gaps, events)
        return _write_batch(conn, session_id, blocks, gaps, events)

    def channels(self, session_id: str) -> list[str]:
        with self._connect() as c:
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
            with self._connect() as c:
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


def integrity(gaps: list[tuple[str, int, int]]) -> dict[str, Any]:
    """A session's data-integrity summary from its gaps as (reason, gaps, samples lost) triples.

    ``samples_lost`` (samples never stored), ``n_gaps`` (gap rows) and
    ``lost_by_reason`` (reason → samples), e.g. ``{"source": 30,
    "spool-error: [Errno 28] No space left on device": 100}``.
    """
    by: dict[str, int] = {}
    for reason, _, n in gaps:
        by[str(reason)] = by.get(str(reason), 0) + int(n or 0)
    return {"samples_lost": sum(by.values()), "n_gaps": int(sum(k for _, k, _ in gaps)), "lost_by_reason": by}


def encode_block(seq: int, block: np.ndarray, cod: str = codec.DEFAULT_CODEC
                 ) -> tuple[int, np.ndarray, bytes, int, str]:
    """Encode one block for :meth:`SessionStore.write_batch` (outside any transaction)."""
    data, crc = codec.encode(block, cod)
    return seq, block, data, crc, cod


def _write_batch(conn: sa.Connection, session_id: str, blocks, gaps, events) -> None:
    if blocks:
        # idempotent by key (session, seq): a chunk the store holds already is not inserted or counted again
        have = set(conn.execute(sa.select(CHUNKS.c.seq).where(
            CHUNKS.c.session_id == session_id, CHUNKS.c.seq.in_([int(b[0]) for b in blocks]))).scalars())
        if have:
            log.warning("session %s: %d chunk(s) already stored, not written again", session_id, len(have))
            blocks = [b for b in blocks if int(b[0]) not in have]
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
