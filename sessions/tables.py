"""The session store's tables (SQLAlchemy Core) and the value conversions they need.

See :mod:`sessions.store` for what each table holds. Dates are stored as naive
UTC; JSON columns hold plain JSON (numpy values converted, NaN/inf as null,
since PostgreSQL's json type has no NaN).
"""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from typing import Any, Mapping

import numpy as np
import sqlalchemy as sa


KINDS = ("live", "imported", "replay")

metadata = sa.MetaData()

SESSIONS = sa.Table(
    "sessions", metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("kind", sa.String(16), nullable=False, index=True),
    sa.Column("rig", sa.String(200), index=True),
    sa.Column("rig_kind", sa.String(32)),
    sa.Column("rig_digest", sa.String(64)),
    sa.Column("rig_toml", sa.Text),
    sa.Column("driver", sa.String(100)),
    sa.Column("driver_options", sa.JSON),
    sa.Column("controller", sa.String(100)),
    sa.Column("gains", sa.JSON),
    sa.Column("user", sa.String(200)),
    sa.Column("software_version", sa.String(100)),
    sa.Column("started_at", sa.DateTime, nullable=False, index=True),
    sa.Column("ended_at", sa.DateTime),
    sa.Column("end_reason", sa.String(200)),
    sa.Column("channels", sa.JSON),
    sa.Column("rate_hz", sa.Float),
    sa.Column("n_samples", sa.BigInteger, nullable=False, default=0),
    sa.Column("t_first", sa.Float),
    sa.Column("t_last", sa.Float),
    sa.Column("nonfinite", sa.JSON),   # channels with a NaN/inf anywhere (no estimator …), in channel order
    sa.Column("meta", sa.JSON),
    sa.Column("spool_mark", sa.BigInteger),   # last spool record held (sessions.spool); NULL: none
)
CHUNKS = sa.Table(
    "session_chunks", metadata,
    sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True),
    # the chunk's key: the session-wide index of its first sample (the recorder's; an importer's
    # running chunk number works too: it only has to grow with t)
    sa.Column("seq", sa.BigInteger, primary_key=True, autoincrement=False),
    sa.Column("t0", sa.Float, nullable=False),
    sa.Column("t1", sa.Float, nullable=False),
    sa.Column("n", sa.Integer, nullable=False),
    sa.Column("ncols", sa.Integer, nullable=False),
    sa.Column("codec", sa.String(16), nullable=False),
    sa.Column("crc32", sa.BigInteger, nullable=False),
    sa.Column("data", sa.LargeBinary, nullable=False),
    sa.Index("ix_session_chunks_t0", "session_id", "t0"),
)
GAPS = sa.Table(
    "session_gaps", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), index=True,
              nullable=False),
    sa.Column("t_from", sa.Float),
    sa.Column("t_to", sa.Float),
    sa.Column("cycle_from", sa.BigInteger),
    sa.Column("cycle_to", sa.BigInteger),
    sa.Column("samples_lost", sa.BigInteger, nullable=False),
    sa.Column("reason", sa.String(200), nullable=False),
)
EVENTS = sa.Table(
    "session_events", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), index=True,
              nullable=False),
    sa.Column("t", sa.Float),
    sa.Column("kind", sa.String(100), nullable=False),
    sa.Column("payload", sa.JSON),
)
ANALYSES = sa.Table(
    "session_analyses", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), index=True,
              nullable=False),
    sa.Column("created_at", sa.DateTime, nullable=False),
    sa.Column("result", sa.JSON),
)
CHILDREN = (CHUNKS, GAPS, EVENTS, ANALYSES)


# --------------------------------------------------------------------------- helpers
def create_or_upgrade(engine: sa.Engine) -> None:
    """Create or migrate the tables to the newest revision (Alembic, race-free: :mod:`sessions.migrations`)."""
    from sessions import migrations

    migrations.upgrade(engine)


def sqlite_pragmas(dbapi_conn, _record) -> None:
    # WAL: readers never block the writer; synchronous=NORMAL is durable against
    # a killed process (only an OS crash can lose the last commits).
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA busy_timeout=10000")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()


def now() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


def to_utc(v: datetime | str) -> datetime:
    """ISO text or datetime → naive UTC (naive input is taken as UTC)."""
    if isinstance(v, str):
        try:
            v = datetime.fromisoformat(v.strip().replace("Z", "+00:00"))
        except ValueError:
            raise ValueError(f"{v!r} is not an ISO 8601 date and time") from None
    if not isinstance(v, datetime):
        raise ValueError(f"{v!r} is not a date and time")
    if v.tzinfo is not None:
        v = v.astimezone(timezone.utc).replace(tzinfo=None)
    return v


def iso(v: datetime | None) -> str | None:
    return None if v is None else v.replace(tzinfo=timezone.utc).isoformat()


def gap_row(session_id: str, g: Mapping[str, Any]) -> dict[str, Any]:
    def opt_int(v):
        return None if v is None or not math.isfinite(v) else int(v)
    return {"session_id": session_id, "t_from": num(g.get("t_from")), "t_to": num(g.get("t_to")),
            "cycle_from": opt_int(g.get("cycle_from")), "cycle_to": opt_int(g.get("cycle_to")),
            "samples_lost": int(g["samples_lost"]), "reason": str(g.get("reason", "overflow"))}


def num(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def clean(o: Any) -> Any:
    """JSON-able copy: numpy arrays and scalars to lists and numbers, NaN/inf to None."""
    if isinstance(o, Mapping):
        return {str(k): clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean(o.tolist())
    if isinstance(o, np.generic):
        return clean(o.item())
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    if isinstance(o, datetime):
        return o.isoformat()
    return str(o)


def dumps(o: Any) -> str:
    return json.dumps(clean(o), allow_nan=False)


def row_dict(r) -> dict[str, Any]:
    """A ``sessions`` row as a dict: dates as ISO text, ``duration`` (s) added."""
    out = dict(r._mapping)
    out.pop("spool_mark", None)     # the recorder's bookkeeping
    for k in ("started_at", "ended_at"):
        if k in out:
            out[k] = iso(out[k])
    if out.get("t_first") is not None and out.get("t_last") is not None:
        out["duration"] = out["t_last"] - out["t_first"]
    else:
        out["duration"] = 0.0
    return out


def rig_kind_of(toml_text: str) -> str | None:
    """``rig.kind`` of a rig TOML text, or None when it cannot be read."""
    import tomllib

    try:
        kind = tomllib.loads(toml_text).get("rig", {}).get("kind")
        return str(kind) if kind else None
    except (tomllib.TOMLDecodeError, AttributeError):
        return None
