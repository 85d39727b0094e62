"""EMCY: the codec (table-driven, and no frame crashes it), and the fault path on the virtual bus:
fault → EMCY → stop (0x603F in the detail) → a start refused naming the fault → reset → restart."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import emcy as em


@pytest.mark.parametrize("data,code,register,words,reg_words", [
    (bytes.fromhex("1023 03 0000000000"), 0x2310, 0x03, "continuous over-current", ["generic", "current"]),
    (bytes.fromhex("1032 05 0000000000"), 0x3210, 0x05, "DC-link over-voltage", ["generic", "voltage"]),
    (bytes.fromhex("1043 09 0000000000"), 0x4310, 0x09, "drive temperature too high", ["generic", "temperature"]),
    (bytes.fromhex("4154 01 0000000000"), 0x5441, 0x01, "drive enable input 1 (on many drives: safe torque off, "
                                                        "STO channel 1)", ["generic"]),
    (bytes.fromhex("1186 21 0000000000"), 0x8611, 0x21, "following error", ["generic", "device profile"]),
    (bytes.fromhex("3081 11 0000000000"), 0x8130, 0x11, "life guard or heartbeat error", ["generic", "communication"]),
    (bytes.fromhex("00FF 81 DEADBEEF01"), 0xFF00, 0x81, "device specific (vendor)", ["generic", "manufacturer"]),
    (bytes.fromhex("0000 00 0000000000"), 0x0000, 0x00, "error reset / no error", []),
    (bytes.fromhex("1523 03 0000000000"), 0x2315, 0x03, "current: continuous over-current (0x2315 is not in the "
                                                        "table)", ["generic", "current"]),
    (bytes.fromhex("23A1 FF 0000000000"), 0xA123, 0xFF, "unknown error code 0xA123",
     ["generic", "current", "voltage", "temperature", "communication", "device profile", "manufacturer", "bit 6"]),
])
def test_decode_table(data, code, register, words, reg_words):
    e = em.decode(data)
    assert (e.code, e.register, e.words, em.register_words(e.register)) == (code, register, words, reg_words)
    assert e.valid and e.reset == (code == 0) and e.vendor == data[3:8]
    assert f"0x{code:04X}" in e.text() and words in e.text()


def test_vendor_bytes_and_json_form():
    e = em.decode(bytes.fromhex("00FF81DEADBEEF01"))
    d = e.as_dict()
    assert d["code_hex"] == "0xFF00" and d["vendor"] == "deadbeef01" and d["register_words"] == ["generic",
                                                                                                 "manufacturer"]


def test_short_frame_is_not_valid_but_decodes():
    e = em.decode(b"\x10")
    assert not e.valid and e.code == 0x0010 and "not a valid EMCY" in e.text()


@given(st.binary(min_size=0, max_size=16))
def test_any_frame_decodes_without_raising(data):
    e = em.decode(data)
    assert 0 <= e.code <= 0xFFFF and 0 <= e.register <= 0xFF and len(e.vendor) == 5
    assert e.valid == (len(data) >= 3)
    assert isinstance(e.text(), str) and e.as_dict()["code_hex"].startswith("0x")


@given(st.binary(min_size=8, max_size=8))
def test_eight_byte_frames_round_trip(data):
    e = em.decode(data)
    assert em.encode(e.code, e.register, e.vendor) == data


@pytest.mark.parametrize("kw,match", [({"code": 0x10000}, "error code"), ({"code": 1, "register": 256}, "register"),
                                      ({"code": 1, "vendor": b"123456"}, "vendor")])
def test_encode_refuses_out_of_range(kw, match):
    with pytest.raises(ValueError, match=match):
        em.encode(**kw)


# --------------------------------------------------------------------------- the fault path on the virtual bus
class _Push:
    """A controller that always asks for 0.5 N m (so a zero in the device's log is the loop's doing)."""

    def step(self, y, r):
        return np.array([0.5])


@pytest.fixture
def bench(channel):
    from drivers.emulator import CanEmulator
    from plant.rig import load_rig

    rig = load_rig("flexarm-default")
    emu = CanEmulator(rig, {"interface": "virtual", "channel": channel}, noise=False).start()
    yield rig, emu
    emu.stop()


def _driver(rig, channel):
    from drivers.registry import make_driver

    return make_driver("canopen", rig, {"channel": channel, "response_timeout_ms": 50, "sdo_timeout_s": 2})


def test_fault_emcy_stop_reset_restart(bench, channel):
    from drivers.base import DriverError
    from server.loop import FakeClock, LoopRunner

    rig, emu = bench
    events = []
    drv = _driver(rig, channel)
    with drv:
        r = LoopRunner(drv, _Push(), rig.sampling.period, FakeClock(), rig=rig,
                       notify=lambda kind, payload: events.append((kind, payload)))
        for _ in range(5):
            assert r.run_once()
        assert emu.commands[-1][1:] == ("torque", pytest.approx(0.5, abs=0.001))
        emu.inject_fault("amplifier", 0x4310)
        while r.run_once():
            pass
        assert r.stop_reason == "error"
        for part in ("'amplifier'", "EMCY 0x4310 drive temperature too high", "temperature",
                     "0x603F = 0x4310", "reset the fault"):
            assert part in r.stop_detail
        # the stopping cycle wrote zero: the faulted drive was never commanded after the fault
        assert emu.commands[-1][1:] == ("torque", 0.0)
    kinds = [k for k, _ in events]
    assert kinds.index("device") < kinds.index("stopped")
    emcy = next(p for k, p in events if k == "device" and p["kind"] == "emcy")["payload"]
    assert (emcy["node"], emcy["code"], emcy["words"], emcy["reset"]) == ("amplifier", 0x4310,
                                                                           "drive temperature too high", False)
    assert emu.device_state("amplifier") == "fault"

    with pytest.raises(DriverError, match=r"fault state: error code 0x603F = 0x4310 \(drive temperature too high\)"
                                          r".*fault-reset"):
        _driver(rig, channel).open()

    out = _driver(rig, channel).reset_faults()
    assert out == [{"node": "amplifier", "node_id": 1, "was": "fault", "fault_code": 0x4310, "fault_hex": "0x4310",
                    "fault": "drive temperature too high", "now": "switch on disabled", "cleared": True,
                    "emcy": [em.decode(bytes(8)).as_dict()]}]
    assert emu.device_state("amplifier") == "switch on disabled"

    with _driver(rig, channel) as drv:
        assert all(drv.read().fresh and drv.read().fault is None for _ in range(5))
        assert emu.device_state("amplifier") == "operation enabled"


def test_only_a_rising_edge_of_bit_7_resets(bench, channel):
    """Controlword 0x80 held from before the fault is no reset; 0x00 then 0x80 is."""
    rig, emu = bench
    dev = emu._device("amplifier")
    dev.controlword(0x80)
    emu.inject_fault("amplifier")
    dev.controlword(0x80)
    assert emu.device_state("amplifier") == "fault" and dev.error_code == 0x2310
    dev.controlword(0x00)
    dev.controlword(0x80)
    assert emu.device_state("amplifier") == "switch on disabled" and dev.error_code == 0


def test_daq_emcy_is_a_fault_until_its_error_reset(bench, channel):
    """An EMCY from the DAQ (node 2, COB-ID 0x82) makes the measurement faulty, naming the device;
    its error-reset EMCY clears it. Both are kept as events."""
    import can

    rig, emu = bench
    other = can.Bus(interface="virtual", channel=channel)
    try:
        with _driver(rig, channel) as drv:
            assert drv.read().fault is None
            other.send(can.Message(arbitration_id=0x82, data=em.encode(0x5000, vendor=b"\x07"), is_extended_id=False))
            m = drv.read()
            assert m.fault is not None and "device 'daq' (id 2): EMCY 0x5000 device hardware" in m.fault
            assert m.fault.count("EMCY") == 1
            other.send(can.Message(arbitration_id=0x82, data=em.encode(0), is_extended_id=False))
            assert drv.read().fault is None
            got = [(e["kind"], e["payload"]["node"], e["payload"]["code"]) for e in drv.events]
            assert got == [("emcy", "daq", 0x5000), ("emcy", "daq", 0)] and drv.health().counters["emcy"] == 2
    finally:
        other.shutdown()


def test_reset_of_an_unknown_node_names_the_amplifiers(bench, channel):
    from plant.errors import InputError

    rig, _ = bench
    with pytest.raises(InputError, match=r"node = 'daq': not an amplifier.*amplifiers: amplifier"):
        _driver(rig, channel).reset_faults("daq")


# --------------------------------------------------------------------------- against the canopen library
def _our_class(code: int) -> str | None:
    return next((words for mask, value, words in em.CLASSES if code & mask == value), None)


def test_classes_agree_with_the_library_wherever_it_has_words():
    """Every one of the 65536 codes: where ``canopen.emcy.EmcyError`` names a class, ours is the
    same class; where it names none, ours names one only for CiA 402's groups (5xxx hardware, 7xxx
    additional modules), and every code gets words."""
    from canopen.emcy import EmcyError

    left_to_us = set()
    for code in range(0x10000):
        theirs = EmcyError(code, 0, b"", 0.0).get_desc().lower()
        ours = _our_class(code)
        assert em.describe(code)
        if theirs:
            assert ours is not None and ours.startswith(theirs), f"0x{code:04X}: ours {ours!r}, theirs {theirs!r}"
        elif ours is not None:
            left_to_us.add((code >> 12, ours))
    assert left_to_us == {(0x5, "device hardware"), (0x7, "additional modules")}


@given(st.binary(min_size=8, max_size=8))
def test_decode_and_reset_as_the_library_consumer(data):
    """The library's EMCY consumer on the same frame: code, register and vendor bytes, and whether
    it clears the node's active errors (class 00xx: error reset)."""
    from canopen.emcy import EmcyConsumer

    c = EmcyConsumer()
    c.on_emcy(0x81, bytes.fromhex("1023030000000000"), 0.0)    # an active error first
    c.on_emcy(0x81, data, 1.0)
    theirs, ours = c.log[-1], em.decode(data)
    assert (ours.code, ours.register, ours.vendor) == (theirs.code, theirs.register, theirs.data)
    assert ours.reset == (c.active == [])


def test_the_library_producer_frames_decode(channel):
    """Frames sent by ``LocalNode.emcy`` (the library's EMCY producer) decode to what was sent."""
    import can
    import canopen

    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        node = canopen.LocalNode(5, canopen.ObjectDictionary())
        net.add_node(node)
        node.emcy.send(0x3210, 0x05, b"\x01\x02\x03\x04\x05")
        node.emcy.reset()
        got = [rx.recv(5.0), rx.recv(5.0)]
        assert [m.arbitration_id for m in got] == [em.EMCY_BASE + 5] * 2
        e, r = em.decode(got[0].data), em.decode(got[1].data)
        assert (e.code, e.register, e.vendor, e.words, e.reset) == (0x3210, 5, b"\x01\x02\x03\x04\x05",
                                                                    "DC-link over-voltage", False)
        assert r.reset and r.code == 0
    finally:
        net.disconnect() if net.bus is not None else None
        rx.shutdown()
