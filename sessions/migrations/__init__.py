"""The session store's schema as Alembic migrations (``versions/``), applied at start-up and on reconnect.

:func:`upgrade` brings a database to the newest revision. On PostgreSQL it
runs in one transaction under a transaction-level advisory lock
(``pg_advisory_xact_lock``), so any number of hosts starting at once on one
fresh or older database migrate it one after the other: the first creates
the tables, the others find them at the newest revision and do nothing. On a
SQLite file an exclusive ``flock`` on ``<file>.migrate-lock`` does the same
for several processes on one machine.

Revision ``0001`` is the schema as it was before Alembic and adopts whatever
exists: it creates missing tables and adds missing nullable columns, so an
older database without an ``alembic_version`` table is brought up to it and
stamped. Later revisions are ordinary Alembic migrations.

Add a revision: copy the newest file in ``versions/``, give it the next id
and ``down_revision``, and write ``upgrade`` (and ``downgrade``) with
``alembic.op``. ``tests/sessions/test_session_migrations.py`` checks that the
newest revision yields the tables of :mod:`sessions.tables`.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

import sqlalchemy as sa

HERE = Path(__file__).resolve().parent
#: the advisory lock's key: any fixed int64 that no other program of the database uses ('armlabmg')
LOCK_KEY = int.from_bytes(b"armlabmg", "big") & 0x7FFF_FFFF_FFFF_FFFF


def config():
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(HERE))
    return cfg


def head() -> str:
    """The newest revision id."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(config()).get_current_head()


def current(engine: sa.Engine) -> str | None:
    """The database's revision (None: no ``alembic_version`` table or row)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as c:
        return MigrationContext.configure(c).get_current_revision()


@contextlib.contextmanager
def _sqlite_file_lock(engine: sa.Engine):
    db = engine.url.database
    if not db or db == ":memory:" or db.startswith("file:"):
        yield
        return
    fd = os.open(f"{db}.migrate-lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def upgrade(engine: sa.Engine, revision: str = "head") -> None:
    """Migrate the database to ``revision`` (default: the newest), race-free (see the module docstring)."""
    from alembic import command

    cfg = config()
    if engine.dialect.name == "postgresql":
        with engine.begin() as conn:
            # held until this transaction ends: the whole migration, DDL included (PostgreSQL's DDL is
            # transactional), happens under it, and the next host's migration starts after our commit
            conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": LOCK_KEY})
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
        return
    with _sqlite_file_lock(engine) if engine.dialect.name == "sqlite" else contextlib.nullcontext():
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
