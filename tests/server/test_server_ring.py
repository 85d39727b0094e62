"""The shared-memory tick ring: order, wrap-around, slow readers, another process."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from server.ring import I_WRITE_SEQ, TickRing


@pytest.fixture
def ring():
    r = TickRing.create(3, capacity=16)
    yield r
    r.close()
    r.unlink()


def rows(a, b):
    return np.array([[k, 2.0 * k, -k] for k in range(a, b)], dtype=float)


def test_append_and_read_in_order(ring):
    for row in rows(0, 10):
        ring.append(row)
    out, first, dropped = ring.read_since(0)
    assert first == 0 and dropped == 0 and np.array_equal(out, rows(0, 10))
    out, first, dropped = ring.read_since(7)
    assert first == 7 and np.array_equal(out, rows(7, 10))
    assert ring.read_since(10)[0].shape == (0, 3)


def test_wrap_around_and_a_lapped_reader_is_told(ring):
    rd = ring.reader(from_start=True)
    for row in rows(0, 12):
        ring.append(row)
    got, first, dropped = rd.read()
    assert np.array_equal(got, rows(0, 12)) and dropped == 0
    for row in rows(12, 50):
        ring.append(row)
    got, first, dropped = rd.read()
    # capacity 16, one slot of margin: the newest 15 rows survive, 23 are reported lost
    assert first == 35 and dropped == 23 and np.array_equal(got, rows(35, 50))
    assert rd.dropped == 23 and rd.seq == 50


def test_latest_and_max_rows(ring):
    for row in rows(0, 20):
        ring.append(row)
    assert np.array_equal(ring.latest(4), rows(16, 20))
    got, first, dropped = ring.read_since(5, max_rows=3)
    assert first == 17 and dropped == 12 and np.array_equal(got, rows(17, 20))


def _writer(name: str, n: int) -> None:
    r = TickRing.attach(name)
    for k in range(n):
        r.append(np.array([k, 2.0 * k, -k], dtype=float))
    r.close()


def test_rows_written_by_another_process():
    r = TickRing.create(3, capacity=4096)
    try:
        p = mp.get_context("spawn").Process(target=_writer, args=(r.name, 3000))
        p.start()
        p.join(60)
        assert p.exitcode == 0 and int(r.ints[I_WRITE_SEQ]) == 3000
        got, first, _ = r.read_since(0)
        assert first == 0 and np.array_equal(got, rows(0, 3000))
    finally:
        r.close()
        r.unlink()


def test_attach_refuses_foreign_memory():
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match="not a tick ring"):
            TickRing.attach(shm.name)
    finally:
        shm.close()
        shm.unlink()
