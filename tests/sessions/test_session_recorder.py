"""The recorder on both backends: exact samples, chunking, storage behind or failing loses nothing."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from drivers import telemetry
from sessions.recorder import Recorder
from sessiondata import live_meta, ticks

NAMES = telemetry.names("flexible_arm")
CYCLE = NAMES.index("cycle")


def cycles_of(store, sid) -> np.ndarray:
    return store.read_samples(sid)[1][:, CYCLE].astype(int)


@pytest.mark.parametrize("block", [1, 7, 100, 333])
def test_every_tick_arrives_exactly(store, block):
    X = ticks("flexible_arm", 1.0)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES).start()
    rec.event(0.25, "setpoint", {"theta": 0.3})
    for i in range(0, len(X), block):
        rec.append(X[i:i + block])
    rec.event(0.75, "gains", {"K": [1, 2]})
    rec.close("stopped")
    s = store.get_session(sid)
    assert s["end_reason"] == "stopped" and s["ended_at"] is not None
    assert s["channels"] == NAMES and s["rate_hz"] == 1000.0 and s["gaps"] == []
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)
    assert store.verify(sid) == {"chunks": 10, "samples": 1000}   # 100 ms chunks at 1 kHz
    st = rec.stats
    assert (st.appended, st.written, st.dropped, st.gaps, st.queued_chunks) == (1000, 1000, 0, 0, 0)
    assert [e["kind"] for e in store.events(sid)] == ["setpoint", "gains"]


def test_one_row_at_a_time_and_flush_by_time(store):
    X = ticks("flexible_arm", 0.05)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES, flush_seconds=0.0).start()   # each append is due
    for row in X:
        rec.append(row)
    rec.close("stopped")
    assert store.verify(sid) == {"chunks": len(X), "samples": len(X)}
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)


class SlowStore:
    """The real store behind a gate: writes wait until the test opens it (storage falling behind)."""

    def __init__(self, store):
        self._store, self.gate = store, threading.Event()

    def apply_spool(self, *a, **kw):
        self.gate.wait()
        return self._store.apply_spool(*a, **kw)

    def __getattr__(self, name):
        return getattr(self._store, name)


@pytest.mark.timeout(60)   # a deadlock guard: append must return while the writer is stuck
def test_storage_falling_behind_loses_nothing(store):
    """Storage stuck for a second of ticks: everything waits in the spool and arrives exactly once."""
    X = ticks("flexible_arm", 2.0)
    slow = SlowStore(store)
    sid = store.create_session(live_meta())
    rec = Recorder(slow, sid, NAMES).start()
    for i in range(0, 1000, 50):          # 1 s while the writer is stuck
        rec.append(X[i:i + 50])
    mid = rec.stats
    assert mid.dropped == 0 and mid.written == 0 and mid.queued_chunks == 10
    slow.gate.set()                        # storage recovers
    for i in range(1000, 2000, 50):
        rec.append(X[i:i + 50])
    assert rec.close("stopped") is True
    st = rec.stats
    assert (st.appended, st.written, st.dropped, st.gaps, st.queued_chunks, st.spooled_chunks) == \
        (2000, 2000, 0, 0, 0, 0)
    s = store.get_session(sid)
    assert s["gaps"] == [] and s["samples_lost"] == 0 and s["n_gaps"] == 0 and s["n_samples"] == 2000
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)
    assert not rec.spool_path.exists()     # stored and closed: the spool is gone


def test_cycles_missing_upstream_become_source_gaps(store):
    X = ticks("flexible_arm", 0.5)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES).start()
    rec.append(X[:100])
    rec.append(X[130:200])            # the ring overran: 30 ticks never reached the recorder
    rec.append(np.vstack([X[200:210], X[215:300]]))   # and 5 inside one block
    rec.close("stopped")
    gaps = store.get_session(sid)["gaps"]
    assert [(g["cycle_from"], g["cycle_to"], g["samples_lost"], g["reason"]) for g in gaps] == \
        [(100, 129, 30, "source"), (210, 214, 5, "source")]
    assert gaps[0]["t_from"] == pytest.approx(X[99, 0] + 1e-3) and gaps[0]["t_to"] == pytest.approx(X[130, 0] - 1e-3)
    assert rec.stats.missing_upstream == 35 and rec.stats.dropped == 0


class FailingStore:
    """The real store, but the first ``n`` writes fail (a database restart, a full disk)."""

    def __init__(self, store, n):
        self._store, self.left = store, n

    def apply_spool(self, *a, **kw):
        if self.left > 0:
            self.left -= 1
            raise OSError("disk full")
        return self._store.apply_spool(*a, **kw)

    def __getattr__(self, name):
        return getattr(self._store, name)


def test_storage_errors_never_reach_the_caller_and_lose_nothing(store, monkeypatch):
    import sessions.recorder as recorder_mod

    monkeypatch.setattr(recorder_mod, "_BACKOFF", (0.0, 0.0))
    X = ticks("flexible_arm", 0.3)
    sid = store.create_session(live_meta())
    failing = FailingStore(store, 3)      # the first batch fails three times, then goes through
    rec = Recorder(failing, sid, NAMES).start()
    rec.append(X[:100])
    rec.append(X[100:])
    assert rec.close("stopped") is True
    st = rec.stats
    assert st.write_errors == 3 and st.dropped == 0 and st.written == 300
    s = store.get_session(sid)
    assert s["gaps"] == [] and s["end_reason"] == "stopped"
    assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)


def test_bad_use_is_refused(store):
    sid = store.create_session(live_meta())
    with pytest.raises(ValueError, match="start with 't'"):
        Recorder(store, sid, ["cycle", "t"])
    rec = Recorder(store, sid, NAMES).start()
    with pytest.raises(ValueError, match="shape"):
        rec.append(np.zeros((3, 4)))
    rec.close("stopped")
    rec.close("again")                    # idempotent
    assert store.get_session(sid)["end_reason"] == "stopped"
    with pytest.raises(RuntimeError, match="closed"):
        rec.append(np.zeros((1, len(NAMES))))


def test_concurrent_recorders_and_requests_share_one_store(store):
    """Two experiments recording at once while requests create, annotate and read sessions."""
    X = ticks("flexible_arm", 2.0)
    sids = [store.create_session(live_meta()) for _ in range(2)]
    recs = [Recorder(store, sid, NAMES).start() for sid in sids]

    def feed(rec):
        for i in range(0, len(X), 10):
            rec.append(X[i:i + 10])

    threads = [threading.Thread(target=feed, args=(r,)) for r in recs]
    for t in threads:
        t.start()
    others = []
    for k in range(20):                       # meanwhile: what REST requests do
        sid = store.create_session(live_meta())
        store.set_channels(sid, NAMES, 1000.0)
        store.add_event(sids[k % 2], float(k), "note", {"k": k})
        store.list_sessions(limit=5)
        store.read_samples(sids[k % 2])
        store.close_session(sid, "stopped")
        others.append(sid)
    for t in threads:
        t.join()
    for r in recs:
        r.close("stopped")
    for r, sid in zip(recs, sids):
        assert r.stats.write_errors == 0 and r.stats.dropped == 0
        assert np.array_equal(store.read_samples(sid)[1], X, equal_nan=True)
        assert len(store.events(sid)) == 10
    assert store.list_sessions()[1] == 22
