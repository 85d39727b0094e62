"""Schema by Alembic: fresh databases, older databases without alembic_version, hosts migrating at once."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from drivers import telemetry
from sessions import migrations
from sessions.store import SessionStore
from sessions.tables import metadata
from sessiondata import ticks, write_session

HERE = Path(__file__).parent


def test_a_fresh_database_gets_the_newest_revision(backend):
    st = SessionStore.from_url(*backend)
    try:
        assert migrations.current(st.engine) == migrations.head() == "0002"
        sid = write_session(st, ticks("flexible_arm", 0.3))
        assert st.verify(sid)["samples"] == 300
    finally:
        st.close()


def test_the_newest_revision_is_the_schema_the_code_uses(backend):
    """Alembic's own comparison of the migrated database with sessions.tables finds no difference."""
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    st = SessionStore.from_url(*backend)
    try:
        with st.engine.connect() as c:
            diff = compare_metadata(MigrationContext.configure(c, opts={"compare_type": True}), metadata)
        if st.backend == "sqlite":   # SQLite's INTEGER is already 64-bit: 0002 leaves the key column alone there
            diff = [d for d in diff if not (isinstance(d, list) and d[0][0] == "modify_type"
                                             and d[0][2:4] == ("session_chunks", "seq"))]
        assert diff == []
    finally:
        st.close()


def old_schema() -> sa.MetaData:
    """The tables an armlab before Alembic created (sessions/tables.py of that time), without
    ``nonfinite``, which an even older one lacked and the store then added at start-up."""
    md = sa.MetaData()
    sa.Table("sessions", md,
             sa.Column("id", sa.String(32), primary_key=True), sa.Column("kind", sa.String(16), nullable=False),
             sa.Column("rig", sa.String(200)), sa.Column("rig_kind", sa.String(32)),
             sa.Column("rig_digest", sa.String(64)), sa.Column("rig_toml", sa.Text),
             sa.Column("driver", sa.String(100)), sa.Column("driver_options", sa.JSON),
             sa.Column("controller", sa.String(100)), sa.Column("gains", sa.JSON), sa.Column("user", sa.String(200)),
             sa.Column("software_version", sa.String(100)), sa.Column("started_at", sa.DateTime, nullable=False),
             sa.Column("ended_at", sa.DateTime), sa.Column("end_reason", sa.String(200)),
             sa.Column("channels", sa.JSON), sa.Column("rate_hz", sa.Float),
             sa.Column("n_samples", sa.BigInteger, nullable=False), sa.Column("t_first", sa.Float),
             sa.Column("t_last", sa.Float), sa.Column("meta", sa.JSON))
    sa.Table("session_chunks", md,
             sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True),
             sa.Column("seq", sa.Integer, primary_key=True, autoincrement=False),
             sa.Column("t0", sa.Float, nullable=False), sa.Column("t1", sa.Float, nullable=False),
             sa.Column("n", sa.Integer, nullable=False), sa.Column("ncols", sa.Integer, nullable=False),
             sa.Column("codec", sa.String(16), nullable=False), sa.Column("crc32", sa.BigInteger, nullable=False),
             sa.Column("data", sa.LargeBinary, nullable=False))
    sa.Table("session_gaps", md, sa.Column("id", sa.Integer, primary_key=True),
             sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id"), nullable=False),
             sa.Column("t_from", sa.Float), sa.Column("t_to", sa.Float), sa.Column("cycle_from", sa.BigInteger),
             sa.Column("cycle_to", sa.BigInteger), sa.Column("samples_lost", sa.BigInteger, nullable=False),
             sa.Column("reason", sa.String(200), nullable=False))
    return md


def test_an_older_database_without_alembic_version_is_migrated_and_keeps_its_data(backend):
    from sessions import chunks

    url, data_dir = backend
    eng = sa.create_engine(url or f"sqlite:///{data_dir / 'armlab.db'}")
    old_schema().create_all(eng)
    X = ticks("flexible_arm", 0.2)
    data, crc = chunks.encode(X, "raw")
    with eng.begin() as c:
        c.execute(sa.text("INSERT INTO sessions (id, kind, rig, started_at, end_reason, channels, rate_hz, "
                          "n_samples, t_first, t_last) VALUES ('a1', 'live', 'flexarm-default', "
                          "'2026-01-02 03:04:05', 'stopped', :ch, 1000.0, 200, :t0, :t1)"),
                  {"ch": __import__("json").dumps(telemetry.names("flexible_arm")), "t0": X[0, 0], "t1": X[-1, 0]})
        c.execute(sa.text("INSERT INTO session_chunks VALUES ('a1', 0, :t0, :t1, 200, :nc, 'raw', :crc, :d)"),
                  {"t0": X[0, 0], "t1": X[-1, 0], "nc": X.shape[1], "crc": crc, "d": data})
        c.execute(sa.text("INSERT INTO session_gaps (session_id, samples_lost, reason) VALUES ('a1', 7, 'overflow')"))
    assert not sa.inspect(eng).has_table("alembic_version")
    eng.dispose()

    st = SessionStore.from_url(*backend)
    try:
        assert migrations.current(st.engine) == migrations.head()
        cols = {c["name"] for c in sa.inspect(st.engine).get_columns("sessions")}
        assert {"nonfinite", "spool_mark"} <= cols
        assert {"session_events", "session_analyses"} <= set(sa.inspect(st.engine).get_table_names())
        s = st.get_session("a1")
        assert s["n_samples"] == 200 and s["samples_lost"] == 7 and s["lost_by_reason"] == {"overflow": 7}
        assert np.array_equal(st.read_samples("a1")[1], X, equal_nan=True)
        sid = write_session(st, X)                  # and it records as a new one does
        assert st.verify(sid)["samples"] == 200
    finally:
        st.close()
    st = SessionStore.from_url(*backend)           # a second start finds the newest revision and does nothing
    assert migrations.current(st.engine) == migrations.head()
    st.close()


CHILD = r"""
import sys
from sessions.store import SessionStore
from sessions import migrations
url, data_dir = sys.argv[1] or None, sys.argv[2]
print("ready", flush=True)
sys.stdin.readline()
st = SessionStore.from_url(url, data_dir)
print(migrations.current(st.engine), flush=True)
st.close()
"""


def migrate_at_once(url: str | None, data_dir: Path, n: int = 3) -> list[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parents[1]), os.environ.get("PYTHONPATH", "")]))
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, url or "", str(data_dir)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(n)]
    try:
        for p in procs:                     # every process has imported everything and waits
            assert p.stdout.readline().strip() == "ready", p.stderr.read()
        for p in procs:                     # then all of them open the store at once
            p.stdin.write("go\n")
            p.stdin.flush()
        out = []
        for p in procs:
            so, se = p.communicate(timeout=120)
            assert p.returncode == 0, se
            out.append(so.strip())
        return out
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()


@pytest.mark.postgres
@pytest.mark.timeout(180)
def test_hosts_starting_at_once_on_one_fresh_postgresql_database_all_succeed(fresh_pg_database, tmp_path):
    assert migrate_at_once(fresh_pg_database, tmp_path) == [migrations.head()] * 3
    eng = sa.create_engine(fresh_pg_database)
    with eng.connect() as c:
        assert c.exec_driver_sql("SELECT count(*) FROM alembic_version").scalar() == 1
    assert set(metadata.tables) <= set(sa.inspect(eng).get_table_names())
    eng.dispose()


@pytest.mark.timeout(180)
def test_processes_starting_at_once_on_one_fresh_sqlite_file_all_succeed(tmp_path):
    assert migrate_at_once(None, tmp_path) == [migrations.head()] * 3
