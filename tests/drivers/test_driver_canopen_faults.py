"""The raw expedited SDO upload used after an error stop: answers, aborts, other frames, silence."""

from __future__ import annotations

import can
import pytest

from drivers.base import DriverError
from drivers.canopen_faults import sdo_upload


class ScriptedBus:
    """Answers a request with the scripted frames (no threads: recv pops them)."""

    def __init__(self, *frames):
        self.frames, self.sent = list(frames), []

    def send(self, msg):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return self.frames.pop(0) if self.frames else None


def frame(cob, data):
    return can.Message(arbitration_id=cob, data=bytes(data), is_extended_id=False)


def test_expedited_answer_with_size_and_other_frames_passed_on():
    emcy = frame(0x81, [0x10, 0x23, 3, 0, 0, 0, 0, 0])
    wrong_object = frame(0x581, [0x4B, 0x41, 0x60, 0, 0x08, 0, 0, 0])
    answer = frame(0x581, [0x4B, 0x3F, 0x60, 0, 0x10, 0x23, 0, 0])   # 2 bytes: 0x2310
    bus, others = ScriptedBus(emcy, wrong_object, answer), []
    assert sdo_upload(bus, 1, 0x603F, 0, 1.0, others.append) == b"\x10\x23"
    assert bytes(bus.sent[0].data) == bytes([0x40, 0x3F, 0x60, 0, 0, 0, 0, 0]) and bus.sent[0].arbitration_id == 0x601
    assert others == [emcy, wrong_object]


def test_abort_names_the_code():
    bus = ScriptedBus(frame(0x581, [0x80, 0x3F, 0x60, 0, 0x00, 0x00, 0x02, 0x06]))
    with pytest.raises(DriverError, match=r"node 1: SDO read 0x603F:00 refused: abort 0x06020000 object does not "
                                          r"exist in the object dictionary"):
        sdo_upload(bus, 1, 0x603F, 0, 1.0)


def test_segmented_answer_is_refused():
    bus = ScriptedBus(frame(0x581, [0x41, 0x3F, 0x60, 0, 0x10, 0, 0, 0]))
    with pytest.raises(DriverError, match="not an expedited answer"):
        sdo_upload(bus, 1, 0x603F, 0, 1.0)


def test_silence_is_an_error_naming_the_object():
    with pytest.raises(DriverError, match=r"node 3: SDO read 0x603F:00: no answer within 0.2 s"):
        sdo_upload(ScriptedBus(), 3, 0x603F, 0, 0.2)


def test_abort_table_covers_the_librarys():
    """Our CiA 301 table 22 has every abort code ``canopen.SdoAbortedError`` knows, with words of
    its own; an unknown code says so."""
    from canopen.sdo.exceptions import SdoAbortedError

    from drivers.canopen_bringup import SDO_ABORTS, abort_words

    assert set(SdoAbortedError.CODES) <= set(SDO_ABORTS)
    assert abort_words(0x06090030) == "0x06090030 invalid value for parameter (download only)"
    assert abort_words(0x12345678) == "0x12345678 not an abort code of CiA 301"
