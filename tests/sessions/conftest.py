"""Fixtures: one session store per backend (SQLite file, PostgreSQL schema), realistic ticks.

Every storage test takes ``store`` and so runs on both backends. PostgreSQL
is ``$ARMLAB_TEST_DATABASE_URL`` or postgres@127.0.0.1:5432/test; each test
gets a fresh schema, dropped afterwards. Where no PostgreSQL answers the
PostgreSQL cases are skipped with the reason, except under ``CI=true``, where
they fail: CI must not pass by skipping the database it is meant to test.
"""

from __future__ import annotations

import os
import uuid
from functools import lru_cache

import pytest
import sqlalchemy as sa

from sessions.store import SessionStore

PG_URL = os.environ.get("ARMLAB_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


@lru_cache(maxsize=1)
def pg_problem() -> str | None:
    """None when PostgreSQL answers, else why not."""
    try:
        eng = sa.create_engine(PG_URL, connect_args={"connect_timeout": 3})
        with eng.connect() as c:
            c.exec_driver_sql("select 1")
        eng.dispose()
        return None
    except Exception as exc:  # any failure to connect is the reason to report
        return f"no PostgreSQL at {sa.make_url(PG_URL).render_as_string(hide_password=True)}: " \
               f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def require_pg() -> None:
    why = pg_problem()
    if why is None:
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{why} (CI=true: PostgreSQL is required, not skipped)")
    pytest.skip(why)


@pytest.fixture
def pg_url():
    """A PostgreSQL URL whose search_path is a fresh schema (dropped afterwards)."""
    require_pg()
    schema = f"armlab_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(PG_URL)
    with admin.begin() as c:
        c.exec_driver_sql(f'CREATE SCHEMA "{schema}"')
    url = sa.make_url(PG_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.begin() as c:
            c.exec_driver_sql(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def backend(request, tmp_path):
    """(url, data_dir) of an empty store on each backend."""
    if request.param == "sqlite":
        yield None, tmp_path
    else:
        yield request.getfixturevalue("pg_url"), tmp_path


@pytest.fixture
def store(backend):
    st = SessionStore.from_url(*backend)
    yield st
    st.close()


@pytest.fixture
def fresh_pg_database():
    """The URL of a new, empty PostgreSQL database ``armlab_<random>`` (dropped afterwards, even if a
    test dropped and recreated it meanwhile). Never the shared ``test`` database."""
    require_pg()
    name = f"armlab_drop_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{name}"')
    try:
        yield sa.make_url(PG_URL).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()

