"""Test data for the session tests: realistic tick rows and ready-made sessions."""

from __future__ import annotations

import os
import sqlite3
from functools import lru_cache

import numpy as np
import sqlalchemy as sa

from drivers import telemetry
from plant.excitation import excitation
from plant.rig import dumps_rig, load_rig, rig_digest
from plant.simulate import simulate
from sessions.store import SessionStore

PG_URL = os.environ.get("ARMLAB_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


def live_meta(rig=ARM, **kw) -> dict:
    meta = {"kind": "live", "rig": rig.name, "rig_kind": rig.kind, "rig_toml": dumps_rig(rig),
            "rig_digest": rig_digest(rig), "driver": "sim", "driver_options": {"seed": 1},
            "controller": "lqr", "gains": {"K": [1.0, 2.0, 3.0]}, "user": "operator",
            "software_version": "test", "started_at": "2026-01-02T03:04:05+00:00"}
    meta.update(kw)
    return meta


@lru_cache(maxsize=8)
def _ticks(kind: str, seconds: float, seed: int) -> np.ndarray:
    rig = ARM if kind == "flexible_arm" else SCARA
    rec = simulate(rig, excitation(rig, "chirp", seconds, seed=seed), seconds, seed=seed)
    names = telemetry.names(kind)
    n = rec.n
    rng = np.random.default_rng(seed)
    h = rig.sampling.period
    lateness = np.abs(rng.normal(0.0, 3e-5, n))
    X = np.full((n, len(names)), np.nan)
    col = {c: i for i, c in enumerate(names)}
    X[:, col["cycle"]] = np.arange(n)
    X[:, col["t"]] = np.arange(n) * h + lateness      # as the loop: when the cycle actually ran
    X[:, col["lateness"]] = lateness
    X[:, col["period"]] = np.r_[h, np.diff(X[:, col["t"]])]
    X[:, col["data_age"]] = 0.0                         # as the sim driver: every measurement fresh
    for c in rec.columns:
        if c in col:
            X[:, col[c]] = rec[c]
    if kind == "flexible_arm":
        X[:, col["setpoint"]] = np.where(np.arange(n) * h >= 0.5, 0.3, 0.0)
        X[:, col["theta_hat"]] = rec["theta"] + rng.normal(0, 1e-4, n)   # the other estimates stay NaN
    else:
        for c in ("sp_theta1", "sp_theta2", "sp_d3", "x", "y", "z"):
            X[:, col[c]] = rng.normal(0, 0.1, n)
    return X


def ticks(kind: str = "flexible_arm", seconds: float = 2.0, seed: int = 1) -> np.ndarray:
    """Realistic tick rows (n, C) of a rig kind, columns as ``drivers.telemetry`` (a fresh copy)."""
    return _ticks(kind, seconds, seed).copy()


def write_session(store: SessionStore, X: np.ndarray, rig=ARM, chunk_rows: int = 100, **meta) -> str:
    """A closed live session holding exactly the rows X (written directly, no recorder thread)."""
    from sessions.store import encode_block

    sid = store.create_session(live_meta(rig, **meta))
    store.set_channels(sid, telemetry.names(rig.kind), rig.sampling.rate)
    store.write_batch(sid, [encode_block(k, X[i:i + chunk_rows])
                            for k, i in enumerate(range(0, len(X), chunk_rows))])
    store.close_session(sid, "stopped")
    return sid


class HeldLock:
    """A real write lock on a store's database, held by another connection until released.

    ``url`` None: the SQLite file ``sqlite_path`` (``BEGIN IMMEDIATE``: no other writer);
    else PostgreSQL (``LOCK TABLE sessions, session_chunks IN EXCLUSIVE MODE``: readers only).
    """

    def __init__(self, url: str | None, sqlite_path=None):
        self.url, self.sqlite_path = url, sqlite_path

    def __enter__(self):
        if not self.url:
            self.conn = sqlite3.connect(str(self.sqlite_path), isolation_level=None, timeout=30)
            self.conn.execute("BEGIN IMMEDIATE")
        else:
            self.eng = sa.create_engine(self.url)
            self.conn = self.eng.connect()
            self.tx = self.conn.begin()
            self.conn.exec_driver_sql("LOCK TABLE sessions, session_chunks IN EXCLUSIVE MODE")
        return self

    def __exit__(self, *_):
        if not self.url:
            self.conn.execute("ROLLBACK")
            self.conn.close()
        else:
            self.tx.rollback()
            self.conn.close()
            self.eng.dispose()


def drop_database(url: str) -> None:
    """``DROP DATABASE … WITH (FORCE)`` (its connections are cut) of a database a fixture made."""
    name = sa.make_url(url).database
    assert name.startswith("armlab_drop_"), name
    admin = sa.create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'DROP DATABASE "{name}" WITH (FORCE)')
    admin.dispose()


def create_database(url: str) -> None:
    name = sa.make_url(url).database
    assert name.startswith("armlab_drop_"), name
    admin = sa.create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{name}"')
    admin.dispose()
