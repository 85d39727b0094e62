"""The recorder's spool: its file format, a store stalled by a real lock, a full disk, offline creation."""

from __future__ import annotations

import os
import struct
import time
import uuid
import zlib

import numpy as np
import pytest

from drivers import telemetry
from sessions import spool as sp
from sessions.recorder import Recorder
from sessiondata import HeldLock, live_meta, ticks

NAMES = telemetry.names("flexible_arm")
CYCLE = NAMES.index("cycle")


def handmade_record(rid: int, kind: int, payload: bytes) -> bytes:
    """A record built from the format in sessions/spool.py's docstring, not with its code."""
    body = struct.pack("<qB3xI", rid, kind, len(payload))
    crc = zlib.crc32(body + payload)
    return b"ASP1" + body + struct.pack("<I", crc) + payload


def test_records_follow_the_documented_format(tmp_path):
    X = ticks("flexible_arm", 0.01)
    path = tmp_path / "a.spool"
    chunk = struct.pack("<qII", 500, *X.shape) + X.astype("<f8").tobytes()
    path.write_bytes(handmade_record(0, sp.META, b'{"id": "x"}') + handmade_record(1, sp.CHUNK, chunk))
    recs = list(sp.read_records(path))
    assert [(r.id, r.kind) for r in recs] == [(0, sp.META), (1, sp.CHUNK)]
    assert recs[0].json() == {"id": "x"}
    first, block = recs[1].chunk()
    assert first == 500 and np.array_equal(block, X, equal_nan=True)
    w = sp.SpoolWriter(path)                     # our writer appends the same bytes as the hand-made ones
    w.append([(sp.GAP, b'{"samples_lost": 3}')])
    w.close()
    assert path.read_bytes().endswith(handmade_record(2, sp.GAP, b'{"samples_lost": 3}'))


@pytest.mark.parametrize("cut", [1, 10, 23, 24, 30])
def test_a_torn_tail_is_detected_and_cut(tmp_path, cut):
    path = tmp_path / "b.spool"
    good = handmade_record(0, sp.META, b"{}") + handmade_record(1, sp.EVENT, b'[1.0, "setpoint", {}]')
    torn = handmade_record(2, sp.EVENT, b'[2.0, "gains", {"K": [1, 2, 3]}]')[:cut]   # a write cut by a crash
    path.write_bytes(good + torn)
    assert [r.id for r in sp.read_records(path)] == [0, 1]
    w = sp.SpoolWriter(path)
    assert w.next_id == 2 and path.stat().st_size == len(good)
    w.append([(sp.CLOSE, b'{"end_reason": "stopped"}')])
    w.close()
    assert [r.kind for r in sp.read_records(path)] == [sp.META, sp.EVENT, sp.CLOSE]


def test_a_corrupt_record_ends_the_file(tmp_path):
    path = tmp_path / "c.spool"
    recs = [handmade_record(i, sp.EVENT, b'[0.5, "note", "abcdefgh"]') for i in range(3)]
    data = bytearray(b"".join(recs))
    data[len(recs[0]) + 30] ^= 0x01          # one bit in the second record's payload
    path.write_bytes(bytes(data))
    assert [r.id for r in sp.read_records(path)] == [0]


def wait_for(pred, timeout=60.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"{what} not reached within {timeout} s"
        time.sleep(0.01)


@pytest.mark.timeout(120)
def test_a_store_stalled_by_a_held_write_lock_loses_and_duplicates_nothing(store, backend):
    url, _ = backend
    X = ticks("flexible_arm", 4.0)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES).start()
    rec.append(X[:500])
    wait_for(lambda: rec.stats.written == 500, what="the first half second stored")
    with HeldLock(url, store.engine.url.database):
        t0 = time.monotonic()
        for i in range(500, 3500, 20):          # 3 s of ticks while no one else can write
            rec.append(X[i:i + 20])
        wait_for(lambda: rec.stats.spooled_chunks == 30, what="every chunk spooled")
        fed_in = time.monotonic() - t0
        stalled = rec.stats
        time.sleep(max(0.0, 3.0 - fed_in))       # the stall under test: the lock is held for 3 s
        assert rec.stats.written == 500          # nothing got past the lock meanwhile
    for i in range(3500, 4000, 20):
        rec.append(X[i:i + 20])
    assert rec.close("stopped") is True
    st = rec.stats
    print(f"stall: {stalled}; appending 3000 ticks took {fed_in * 1e3:.0f} ms; end: {st}")
    assert stalled.written == 500 and stalled.queued_chunks == 30 and stalled.dropped == 0
    assert (st.appended, st.written, st.dropped, st.queued_chunks, st.spooled_chunks) == (4000, 4000, 0, 0, 0)
    s = store.get_session(sid)
    assert s["n_samples"] == 4000 and s["samples_lost"] == 0 and s["gaps"] == [] and s["end_reason"] == "stopped"
    names, Y = store.read_samples(sid)
    assert np.array_equal(Y[:, CYCLE], np.arange(4000))     # each tick once, in order
    assert np.array_equal(Y, X, equal_nan=True)
    assert store.verify(sid) == {"chunks": 40, "samples": 4000}
    assert not rec.spool_path.exists()


def test_a_full_disk_is_the_only_loss_and_it_is_counted(store, tmp_path):
    """The spool file is /dev/full (every write fails with ENOSPC): the loss is a gap with its reason."""
    spool_dir = tmp_path / "full"
    sid = store.create_session(live_meta())
    spool_dir.mkdir()
    os.symlink("/dev/full", sp.path_for(spool_dir, sid))
    X = ticks("flexible_arm", 0.5)
    rec = Recorder(store, sid, NAMES, spool_dir=spool_dir).start()
    rec.event(0.1, "setpoint", {"theta": 0.2})
    for i in range(0, 500, 50):
        rec.append(X[i:i + 50])
    assert rec.close("stopped") is True
    st = rec.stats
    assert st.dropped == 500 and st.written == 0 and st.gaps >= 1
    s = store.get_session(sid)
    assert s["end_reason"] == "stopped" and s["channels"] == NAMES and s["n_samples"] == 0
    assert s["samples_lost"] == 500 and s["n_gaps"] == len(s["gaps"]) >= 1
    (reason,) = s["lost_by_reason"]
    assert reason.startswith("spool-error: ") and "No space left on device" in reason
    lost = set()
    for g in s["gaps"]:
        lost |= set(range(g["cycle_from"], g["cycle_to"] + 1))
        assert g["samples_lost"] == g["cycle_to"] - g["cycle_from"] + 1
    assert lost == set(range(500))
    assert [e["kind"] for e in store.events(sid)] == ["setpoint"]
    items, _ = store.list_sessions()
    (item,) = [i for i in items if i["id"] == sid]
    assert (item["samples_lost"], item["n_gaps"], item["lost_by_reason"]) == \
        (500, s["n_gaps"], s["lost_by_reason"])


def test_the_recorder_creates_its_session_from_meta(store):
    """With ``meta`` the recorder makes the session row itself (recording can start while the store is away)."""
    sid = uuid.uuid4().hex
    X = ticks("flexible_arm", 0.3)
    rec = Recorder(store, sid, NAMES, meta=live_meta(note="offline start")).start()
    rec.append(X)
    rec.event(0.2, "gains", {"K": [1.0]})
    assert rec.close("estop") is True
    s = store.get_session(sid)
    assert s["end_reason"] == "estop" and s["rig"] == "flexarm-default" and s["meta"] == {"note": "offline start"}
    assert s["channels"] == NAMES and s["started_at"] == "2026-01-02T03:04:05+00:00"
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)
    assert store.events(sid) == [{"t": 0.2, "kind": "gains", "payload": {"K": [1.0]}}]


def test_a_spool_left_behind_is_stored_once_at_the_next_start(store, backend):
    """A recorder whose process died: its spool (half already in the store) is stored exactly once."""
    url, data_dir = backend
    X = ticks("flexible_arm", 1.0)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES).start()
    rec.append(X[:400])
    wait_for(lambda: rec.stats.written == 400, what="400 samples stored")
    store.unregister_recorder(rec)            # as after the process died: nothing owns the file now
    # the rest reaches the spool but not the store: written straight into the file, as the dead process did
    w = sp.SpoolWriter(rec.spool_path)
    w.append([(sp.CHUNK, sp.chunk_payload(400 + k * 100, X[400 + k * 100:500 + k * 100])) for k in range(6)])
    w.append([(sp.EVENT, sp.json_payload([0.9, "note", "late"]))])
    w.close()
    with open(rec.spool_path, "ab") as f:
        f.write(handmade_record(99, sp.EVENT, b"[1.0, ")[:17])   # and a torn last write
    from sessions.store import SessionStore

    st2 = SessionStore.from_url(url, data_dir)
    try:
        assert st2.mark_unfinished_crashed() == [sid]
        s = st2.get_session(sid)
        assert s["end_reason"] == "crashed" and s["n_samples"] == 1000 and s["gaps"] == []
        Y = st2.read_samples(sid)[1]
        assert np.array_equal(Y[:, CYCLE], np.arange(1000)) and np.array_equal(Y, X, equal_nan=True)
        assert [e["payload"] for e in st2.events(sid)] == ["late"]
        assert not rec.spool_path.exists()
    finally:
        st2.close()
