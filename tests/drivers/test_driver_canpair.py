"""The socket-pair python-can bus (drivers.canpair): frames cross a process boundary intact and
in order, and the end of the other process is seen."""

from __future__ import annotations

import os

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.canpair import PairBus, decode_frame, encode_frame, pair


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_frame_round_trip(can_id, data, ext):
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=ext)
    got = decode_frame(encode_frame(msg))
    assert got.arbitration_id == can_id and bytes(got.data) == data and got.is_extended_id == ext
    assert got.dlc == len(data) and not got.is_remote_frame


def test_remote_frame_keeps_its_dlc():
    got = decode_frame(encode_frame(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=6,
                                                is_extended_id=False)))
    assert got.is_remote_frame and got.dlc == 6 and len(got.data) == 0


def test_more_than_eight_bytes_is_refused():
    with pytest.raises(ValueError, match="8"):
        encode_frame(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))


def test_frames_cross_a_process_in_order_and_the_end_is_seen():
    """A forked child echoes every frame with id + 1 and exits after the frame with id 0x7FF."""
    bus, far = pair("test")
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            bus._sock.close()
            child = PairBus("child", sock=far)
            while True:
                m = child.recv(10.0)
                if m is None or m.arbitration_id == 0x7FF:
                    break
                child.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=False))
            code = 0
        finally:
            os._exit(code)
    far.close()
    try:
        sent = [(i, bytes([i & 0xFF] * (i % 9))) for i in range(0x100, 0x300)]
        got = []
        for j in range(0, len(sent), 32):   # in bursts: both queues are bounded (a CAN controller's too)
            for i, data in sent[j:j + 32]:
                bus.send(can.Message(arbitration_id=i, data=data, is_extended_id=False))
            got += [bus.recv(10.0) for _ in sent[j:j + 32]]
        assert [(m.arbitration_id - 1, bytes(m.data)) for m in got] == sent
        bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        assert os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == 0
        assert bus.recv(1.0) is None and bus.peer_closed
    finally:
        bus.shutdown()


def test_needs_a_seqpacket_socket():
    import socket

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    with pytest.raises(ValueError, match="SOCK_SEQPACKET"):
        PairBus(sock=a)
    a.close()
    b.close()
