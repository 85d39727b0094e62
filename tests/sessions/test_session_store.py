"""The storage suite: the same tests on SQLite and on PostgreSQL (the ``store`` fixture)."""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pytest
import sqlalchemy as sa

from drivers import telemetry
from sessions import chunks
from sessions.store import CHUNKS, SessionNotFound, SessionStore, encode_block
from sessiondata import ARM, SCARA, live_meta, ticks, write_session


def test_create_get_roundtrip_of_metadata(store):
    sid = store.create_session(live_meta(note="first run", tags=["a", "b"], gains={"K": np.array([1.5, np.nan])}))
    assert len(sid) == 32 and int(sid, 16) >= 0
    s = store.get_session(sid)
    assert s["kind"] == "live" and s["rig"] == "flexarm-default" and s["rig_kind"] == "flexible_arm"
    assert s["driver"] == "sim" and s["driver_options"] == {"seed": 1} and s["controller"] == "lqr"
    assert s["gains"] == {"K": [1.5, None]}          # numpy → lists, NaN → null (PostgreSQL json has no NaN)
    assert s["user"] == "operator" and s["software_version"] == "test"
    assert s["started_at"] == "2026-01-02T03:04:05+00:00"
    assert s["meta"] == {"note": "first run", "tags": ["a", "b"]}
    assert s["end_reason"] is None and s["ended_at"] is None and s["n_samples"] == 0
    assert s["rig_toml"].startswith("[rig]") and s["gaps"] == [] and s["analyses"] == []


def test_started_at_in_another_zone_is_stored_as_utc(store):
    sid = store.create_session(live_meta(started_at="2026-01-02T10:04:05+07:00"))
    assert store.get_session(sid)["started_at"] == "2026-01-02T03:04:05+00:00"


def test_unknown_kind_and_unknown_session(store):
    with pytest.raises(ValueError, match="kind"):
        store.create_session(live_meta(kind="bogus"))
    for call in (lambda: store.get_session("0" * 32), lambda: store.close_session("0" * 32, "stopped"),
                 lambda: store.delete_session("0" * 32), lambda: store.events("0" * 32),
                 lambda: store.add_event("0" * 32, 0.0, "x", {}), lambda: store.attach_analysis("0" * 32, {})):
        with pytest.raises(SessionNotFound):
            call()


def test_samples_roundtrip_exactly_and_by_time_window(store):
    X = ticks("flexible_arm", 2.0)
    sid = write_session(store, X)
    names, Y = store.read_samples(sid)
    assert names == telemetry.names("flexible_arm")
    assert Y.shape == X.shape and np.array_equal(Y, X, equal_nan=True)
    t = X[:, 0]
    _, W = store.read_samples(sid, t0=t[250], t1=t[1249])
    assert np.array_equal(W, X[250:1250], equal_nan=True)
    s = store.get_session(sid)
    assert s["n_samples"] == len(X) and s["t_first"] == t[0] and s["t_last"] == t[-1]
    assert s["duration"] == pytest.approx(t[-1] - t[0])
    assert store.verify(sid) == {"chunks": 20, "samples": len(X)}


def test_chunk_iterator_pages_through_long_sessions(store):
    X = ticks("scara", 1.5)
    sid = write_session(store, X, rig=SCARA, chunk_rows=10)   # 150 chunks: more than one page
    blocks = list(store.iter_chunks(sid))
    assert len(blocks) == 150 and all(b.shape == (10, X.shape[1]) for b in blocks)
    assert np.array_equal(np.concatenate(blocks), X, equal_nan=True)
    regrouped = list(store.iter_blocks(sid, rows=64))
    assert [len(b) for b in regrouped[:-1]] == [64] * (len(regrouped) - 1)
    assert np.array_equal(np.concatenate(regrouped), X, equal_nan=True)


def test_both_codecs_are_readable(store):
    X = ticks("flexible_arm", 0.5)
    sid = store.create_session(live_meta())
    store.set_channels(sid, telemetry.names("flexible_arm"), 1000.0)
    store.write_batch(sid, [encode_block(0, X[:200], "raw"), encode_block(1, X[200:], "zlib")])
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)


def test_a_corrupt_chunk_is_detected_not_returned(store):
    X = ticks("flexible_arm", 0.3)
    sid = write_session(store, X)
    with store.engine.begin() as c:
        data = c.execute(sa.select(CHUNKS.c.data).where(CHUNKS.c.session_id == sid, CHUNKS.c.seq == 1)).scalar_one()
        bad = bytearray(data)
        bad[17] ^= 0x40
        c.execute(CHUNKS.update().where(CHUNKS.c.session_id == sid, CHUNKS.c.seq == 1).values(data=bytes(bad)))
    with pytest.raises(chunks.CorruptChunk, match="chunk 1: checksum"):
        store.read_samples(sid)
    with pytest.raises(chunks.CorruptChunk):
        store.verify(sid)


def test_set_channels_once(store):
    sid = store.create_session(live_meta())
    store.set_channels(sid, ["t", "a"], 100.0)
    store.set_channels(sid, ["t", "a"], 100.0)
    with pytest.raises(ValueError, match="already"):
        store.set_channels(sid, ["t", "b"], 100.0)


def test_list_filters_paginates_newest_first(store):
    ids = {}
    for day, rig, kind in [(1, "flexarm-default", "live"), (2, "chula2-default", "live"),
                           (3, "flexarm-default", "imported"), (4, "flexarm-default", "live")]:
        ids[day] = store.create_session(live_meta(rig=ARM, kind=kind, started_at=f"2026-03-0{day}T12:00:00Z"))
        if rig != ARM.name:
            with store.engine.begin() as c:
                c.execute(sa.text("UPDATE sessions SET rig = :r WHERE id = :i"), {"r": rig, "i": ids[day]})
    items, total = store.list_sessions()
    assert total == 4 and [s["id"] for s in items] == [ids[4], ids[3], ids[2], ids[1]]
    assert "rig_toml" not in items[0] and "meta" not in items[0]
    items, total = store.list_sessions(limit=2, offset=1)
    assert total == 4 and [s["id"] for s in items] == [ids[3], ids[2]]
    assert store.list_sessions(rig="chula2-default")[1] == 1
    assert [s["id"] for s in store.list_sessions(kind="imported")[0]] == [ids[3]]
    since = datetime(2026, 3, 2, tzinfo=timezone.utc)
    items, total = store.list_sessions(since=since, until="2026-03-04T00:00:00+00:00")
    assert total == 2 and {s["id"] for s in items} == {ids[2], ids[3]}
    assert store.list_sessions(rig="nope") == ([], 0)


def test_events_in_order_with_payloads(store):
    sid = store.create_session(live_meta())
    store.add_event(sid, 0.5, "setpoint", {"theta": 1.0})
    store.add_event(sid, 1.25, "gains", {"K": np.arange(3.0)})
    store.add_event(sid, None, "note", "free text")
    assert store.events(sid) == [{"t": 0.5, "kind": "setpoint", "payload": {"theta": 1.0}},
                                 {"t": 1.25, "kind": "gains", "payload": {"K": [0.0, 1.0, 2.0]}},
                                 {"t": None, "kind": "note", "payload": "free text"}]


def test_gaps_and_analyses_attach(store):
    sid = write_session(store, ticks("flexible_arm", 0.2))
    store.add_gap(sid, {"t_from": 0.1, "t_to": 0.15, "cycle_from": 100, "cycle_to": 150, "samples_lost": 51,
                        "reason": "overflow"})
    a1 = store.attach_analysis(sid, {"verdict": ["hub_coulomb_friction"], "score": np.float64(0.8)})
    a2 = store.attach_analysis(sid, {"verdict": []})
    s = store.get_session(sid)
    assert s["gaps"] == [{"t_from": 0.1, "t_to": 0.15, "cycle_from": 100, "cycle_to": 150, "samples_lost": 51,
                          "reason": "overflow"}]
    assert s["samples_lost"] == 51
    assert [a["id"] for a in s["analyses"]] == [a1, a2]
    assert s["analyses"][0]["result"] == {"verdict": ["hub_coulomb_friction"], "score": 0.8}


def test_close_and_mark_unfinished_crashed(store):
    done = write_session(store, ticks("flexible_arm", 0.2))
    open_with_data = store.create_session(live_meta(started_at="2026-01-02T03:04:05Z"))
    X = ticks("flexible_arm", 0.3)
    store.set_channels(open_with_data, telemetry.names("flexible_arm"), 1000.0)
    store.write_batch(open_with_data, [encode_block(0, X)])
    open_empty = store.create_session(live_meta())
    crashed = store.mark_unfinished_crashed()
    assert sorted(crashed) == sorted([open_with_data, open_empty])
    assert store.get_session(done)["end_reason"] == "stopped"
    s = store.get_session(open_with_data)
    assert s["end_reason"] == "crashed" and s["n_samples"] == len(X)
    end = datetime.fromisoformat(s["ended_at"]) - datetime.fromisoformat(s["started_at"])
    assert end.total_seconds() == pytest.approx(X[-1, 0], abs=1e-6)     # start + last stored sample
    assert np.array_equal(store.read_samples(open_with_data)[1], X, equal_nan=True)
    assert store.mark_unfinished_crashed() == []


def test_delete_removes_everything_of_that_session_only(store):
    keep = write_session(store, ticks("flexible_arm", 0.2))
    gone = write_session(store, ticks("flexible_arm", 0.2))
    store.add_event(gone, 0.1, "setpoint", {})
    store.add_gap(gone, {"samples_lost": 3})
    store.attach_analysis(gone, {"x": 1})
    store.delete_session(gone)
    with pytest.raises(SessionNotFound):
        store.get_session(gone)
    from sessions.tables import CHILDREN
    with store.engine.connect() as c:
        for t in CHILDREN:
            assert c.execute(sa.select(sa.func.count()).select_from(t).where(t.c.session_id == gone)).scalar() == 0
    assert store.verify(keep)["samples"] == 200


def test_find_ids_by_prefix(store):
    sid = store.create_session(live_meta())
    assert store.find_ids(sid[:6]) == [sid]
    assert store.find_ids("zz'; drop") == [] and store.find_ids("") == []


def test_reopening_keeps_everything(backend):
    st = SessionStore.from_url(*backend)
    X = ticks("flexible_arm", 0.4)
    sid = write_session(st, X)
    st.close()
    st2 = SessionStore.from_url(*backend)
    assert np.array_equal(st2.read_samples(sid)[1], X, equal_nan=True)
    st2.close()


def test_sqlite_file_is_in_wal_mode(tmp_path):
    st = SessionStore.from_url(None, tmp_path)
    assert (tmp_path / "armlab.db").exists()
    with st.engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    st.close()


def test_postgresql_url_without_driver_means_psycopg(pg_url):
    st = SessionStore.from_url(pg_url.replace("postgresql+psycopg://", "postgresql://"), None)
    assert st.backend == "postgresql" and st.engine.dialect.driver == "psycopg"
    st.close()
