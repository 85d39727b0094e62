"""The ``canopen`` driver against CiA 402 drives written from the standard (``standard_drive.py``
and its EDS, not our emulator), three of them for the SCARA on the virtual bus: bring-up to
*operation enabled*, torque cycles, a fault (EMCY + statusword) ending the run, the fault reset,
a restart; the bring-up's refusals in words; the heartbeat supervision; drives that leave
operation enabled by themselves; the flexible arm on a standard drive and a standard CiA 401 DAQ."""

from __future__ import annotations

import time
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from drivers.base import DriverError
from drivers.canopen_map import default_map_path
from drivers.registry import make_driver
from plant.rig import load_rig
from server.loop import FakeClock, LoopRunner
from standard_drive import StandardDrive   # tests/drivers is on sys.path (no packages)

#: what the driver commands: raw 100 in each drive's 0x6071 with the built-in SCARA scaling
U = np.array([30.0, 10.0, 50.0])
RAW = 100


class _Push:
    def step(self, y, r):
        return U


class Bench:
    """Three standard drives (nodes 1-3) on a virtual channel, and a sniffer of every frame."""

    def __init__(self, channel: str, overrides: dict[int, dict] | None = None):
        overrides = overrides or {}
        self.channel = channel
        self.net = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.net.NOTIFIER_CYCLE = 0.05   # a quick stop of its notifier thread
        self.net.connect()
        self.sniffer = can.Bus(interface="virtual", channel=channel)
        self.drives = [StandardDrive(self.net, nid, **overrides.get(nid, {})) for nid in (1, 2, 3)]
        self.rig = load_rig("chula2-default")

    def driver(self, **options):
        opts = {"channel": self.channel, "response_timeout_ms": 100, "sdo_timeout_s": 2, "heartbeat_ms": 100,
                "boot_timeout_s": 5} | options
        return make_driver("canopen", self.rig, opts)

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.sniffer.recv(0.0)) is not None:
            out.append(msg)
        return out

    def close(self):
        for d in self.drives:
            d.power_off()
        self.net.disconnect()
        self.sniffer.shutdown()


@pytest.fixture
def bench(channel):
    b = Bench(channel)
    for d in b.drives:
        d.power_on()
    yield b
    b.close()


def _no_torque_unless_enabled(drive: StandardDrive) -> None:
    """No frame with a non-zero 0x6071 ever reached the drive outside operation enabled (as it
    arrived, by RPDO, and by SDO), and none was applied."""
    sent = [r for r in drive.received if r[4].get(0x6071, 0) != 0 and r[1] != "operation enabled"]
    assert not sent, f"node {drive.id}: non-zero target torque sent outside operation enabled: {sent[:5]}"
    assert any(r[4].get(0x6071, 0) != 0 for r in drive.received)    # the check had something to check
    bad = [a for a in drive.applied if a[3] != 0 and a[1] != "operation enabled"]
    assert not bad, f"node {drive.id}: non-zero target torque applied outside operation enabled: {bad[:5]}"
    assert all(int.from_bytes(v, "little") == 0 for i, _, v in drive.sdo_writes if i == 0x6071)


def test_bring_up_cycles_fault_reset_restart(bench):
    drives = bench.drives
    drv = bench.driver()
    events = []
    with drv:
        assert [d.state for d in drives] == ["operation enabled"] * 3 and [d.nmt for d in drives] == ["OPERATIONAL"] * 3
        assert [d._mode() for d in drives] == [10, 10, 10]
        ident = drv.identities["joint2"]
        assert (ident["device_type"], ident["vendor_id"], ident["product_code"], ident["serial"]) == \
            (0x00020192, 0x00A4B1AB, 0x402, 0x5E000002)
        # the factory PDOs the mapping does not use are switched off (RPDO2, TPDO3 and TPDO4 were valid)
        assert drv.identities["joint1"]["disabled_pdos"] == ["RPDO2 0x301", "TPDO3 0x381", "TPDO4 0x481"]
        bench.frames()
        r = LoopRunner(drv, _Push(), bench.rig.sampling.period, FakeClock(), rig=bench.rig,
                       notify=lambda kind, payload: events.append((kind, payload)))
        for _ in range(30):
            assert r.run_once()
        cyc = bench.frames()
        cobs = {m.arbitration_id for m in cyc}
        assert cobs - {0x80, 0x701, 0x702, 0x703} == {0x181, 0x281, 0x182, 0x282, 0x183, 0x283, 0x201, 0x202, 0x203}
        assert all(d.torque == RAW for d in drives)          # what was commanded reaches 0x6071 at the SYNC
        m = drv.read()
        assert m.fresh and m.fault is None
        assert m.y[0] > 0 and m.y[3] > 0 and m.y[5] > 0     # the motors turn the way they are pushed
        assert m.y[3] == pytest.approx(drives[0].velocity * 1e-5)

        # a fault: EMCY + statusword (fault reaction active, then fault) at a SYNC; the run ends
        drives[1].fault(0x2310, at_sync=drives[1].syncs + 3)
        deadline = time.monotonic() + 30
        while r.run_once():
            assert time.monotonic() < deadline, "the fault did not stop the run"
        assert r.stop_reason == "error"
        for part in ("'joint2'", "EMCY 0x2310 continuous over-current", "0x603F = 0x2310", "reset the fault"):
            assert part in r.stop_detail
    assert drives[1].state == "fault"
    for d in drives:
        _no_torque_unless_enabled(d)
    emcy = [p["payload"] for k, p in events if k == "device" and p["kind"] == "emcy"]
    assert [(e["node"], e["code"], e["register_words"]) for e in emcy] == [("joint2", 0x2310, ["generic", "current"])]

    with pytest.raises(DriverError, match=r"'joint2' \(id 2\) is in the CiA 402 fault state: error code 0x603F = "
                                          r"0x2310 \(continuous over-current\)"):
        bench.driver().open()
    out = bench.driver().reset_faults()
    j2 = next(o for o in out if o["node"] == "joint2")
    assert (j2["was"], j2["fault_code"], j2["now"], j2["cleared"]) == ("fault", 0x2310, "switch on disabled", True)
    assert [e["code"] for e in j2["emcy"]] == [0]
    assert [o["was"] for o in out if o["node"] != "joint2"] == ["ready to switch on"] * 2   # the close: shutdown (0x06)

    with bench.driver() as drv:
        assert all(drv.read().fault is None for _ in range(5))
        assert [d.state for d in drives] == ["operation enabled"] * 3
    for d in drives:
        _no_torque_unless_enabled(d)


@pytest.mark.parametrize("overrides,match", [
    ({2: {"supported_modes": 0x188}},
     r"'joint2' \(id 2\): 0x6502 supported drive modes = 0x00000188 lacks cyclic synchronous torque \(bit 9\)"),
    ({3: {"device_type": 0x000F0191}},
     r"'joint3' \(id 3\): 0x1000 device type = 0x000F0191 is profile 401 .* needs profile 402"),
])
def test_bring_up_refuses_a_drive_the_mapping_cannot_use(channel, overrides, match):
    b = Bench(channel, overrides)
    try:
        for d in b.drives:
            d.power_on()
        with pytest.raises(DriverError, match=match):
            b.driver().open()
        assert all(d.state == "switch on disabled" for d in b.drives)   # nothing was enabled
    finally:
        b.close()


def test_a_silent_node_is_named_at_boot(channel):
    b = Bench(channel)
    try:
        for d in b.drives[:2]:
            d.power_on()
        b.drives[2].node.remove_network()      # node 3 unpowered: it neither boots nor answers
        with pytest.raises(DriverError, match=r"no boot-up message .* within 0.5 s of NMT reset communication from "
                                              r"amplifier 'joint3' \(id 3\)"):
            b.driver(boot_timeout_s=0.5).open()
    finally:
        b.close()


def test_an_sdo_abort_is_given_in_words(bench, tmp_path: Path):
    text = default_map_path().read_text(encoding="utf-8").replace(
        '{ object = 0x6076, subindex = 0, type = "u32", value = 100000 },',
        '{ object = 0x6076, subindex = 0, type = "u32", value = 100000 },\n'
        '  { object = 0x6077, subindex = 0, type = "i16", value = 1 },', 1)
    (tmp_path / "map.toml").write_text(text, encoding="utf-8")
    with pytest.raises(DriverError, match=r"amplifier 'joint2' \(id 2\): SDO write 0x6077:00 = 0x1 refused: abort "
                                          r"0x06010002 attempt to write a read only object"):
        bench.driver(map_file=str(tmp_path / "map.toml")).open()


def _run_until_fault(drv, deadline_s=30.0):
    deadline = time.monotonic() + deadline_s
    while (m := drv.read()).fault is None:
        assert time.monotonic() < deadline, "no fault"
    return m.fault


def test_heartbeat_supervision(bench):
    with bench.driver(heartbeat_ms=50) as drv:
        assert drv.read().fault is None
        bench.drives[0].node.nmt.send_command(0x80)      # the drive drops to pre-operational by itself
        fault = _run_until_fault(drv)
        assert "amplifier 'joint1' (id 1): heartbeat says NMT pre-operational (0x7F)" in fault
    with bench.driver(heartbeat_ms=50, heartbeat_timeout_ms=250) as drv:
        assert drv.read().fault is None
        bench.drives[2].node.nmt.stop_heartbeat()        # a heartbeat that stops
        fault = _run_until_fault(drv)
        assert "amplifier 'joint3' (id 3): no heartbeat for" in fault and "0x1017 = 50 ms" in fault


def test_identity_expected_by_the_mapping(bench, tmp_path: Path):
    """``vendor_id``/``product_code`` of a node are compared with 0x1018:01/02; a mismatch names both."""
    base = default_map_path().read_text(encoding="utf-8")
    ok = base.replace("[scara.nodes.joint1]\nnode_id = 1\n",
                      "[scara.nodes.joint1]\nnode_id = 1\nvendor_id = 0x00A4B1AB\nproduct_code = 0x402\n", 1)
    wrong = ok.replace("product_code = 0x402", "product_code = 0x403", 1)
    assert ok != base
    (tmp_path / "ok.toml").write_text(ok, encoding="utf-8")
    (tmp_path / "wrong.toml").write_text(wrong, encoding="utf-8")
    with bench.driver(map_file=str(tmp_path / "ok.toml")) as drv:
        assert drv.read().fault is None
    with pytest.raises(DriverError, match=r"amplifier 'joint1' \(id 1\): 0x1018:02 product code = 0x00000402; the "
                                          r"mapping expects 0x00000403"):
        bench.driver(map_file=str(tmp_path / "wrong.toml")).open()


def test_a_sync_cob_id_of_the_mapping_reaches_0x1005(bench, tmp_path: Path):
    """A SYNC on another COB-ID than the default 0x080: the drives are told by 0x1005 (else they
    would never hear a SYNC, and no TPDO would answer)."""
    text = default_map_path().read_text(encoding="utf-8").replace("cob_id = 0x080", "cob_id = 0x090", 1)
    (tmp_path / "map.toml").write_text(text, encoding="utf-8")
    with bench.driver(map_file=str(tmp_path / "map.toml")) as drv:
        assert all(drv.read().fresh for _ in range(5))
        assert [d.raw(0x1005) for d in bench.drives] == [0x090] * 3


def test_pdos_moved_to_other_cob_ids(bench, tmp_path: Path):
    """A mapping whose TPDO2 of joint1 sits on 0x381 (the factory TPDO3's): the drive refuses a COB-ID
    change while a PDO is valid (CiA 301: bits 0-29 fixed while bit 31 is 0), so the driver first
    invalidates the PDO under its old COB-ID, and frees 0x381 by disabling TPDO3 before."""
    text = default_map_path().read_text(encoding="utf-8")
    assert text.count("cob_id = 0x281\n") == 2        # arm and SCARA
    head, tail = text.split("[scara.nodes.joint1]", 1)
    moved = head + "[scara.nodes.joint1]" + tail.replace("cob_id = 0x281", "cob_id = 0x381", 1)
    (tmp_path / "map.toml").write_text(moved, encoding="utf-8")
    with bench.driver(map_file=str(tmp_path / "map.toml")) as drv:
        bench.frames()
        assert all(drv.read().fresh for _ in range(5))
        cobs = {m.arbitration_id for m in bench.frames()}
        assert 0x381 in cobs and 0x281 not in cobs
        assert bench.drives[0].raw(0x1801, 1) == 0x381 and bench.drives[0].raw(0x1802, 1) & 0x80000000


@pytest.mark.parametrize("event", ["fault", "enable lost"])
def test_the_driver_itself_sends_no_torque_to_a_drive_not_enabled(bench, event):
    """Without the loop's interlocks: the driver is asked for torque every cycle, before and after
    a drive leaves operation enabled (a fault, or its own enable input dropping at a SYNC); what
    reaches the drives outside operation enabled is zero."""
    from drivers.base import Command

    drv = bench.driver()
    with drv:
        for _ in range(5):
            drv.read()
            drv.write(Command(U))
        d = bench.drives[2]
        if event == "fault":
            d.fault(0x7121, at_sync=d.syncs + 2)
        else:
            d.lose_enable(at_sync=d.syncs + 2)
        faults = 0
        deadline = time.monotonic() + 30
        while faults < 5:                       # keep asking for torque for 5 cycles after the fault is seen
            assert time.monotonic() < deadline
            faults += drv.read().fault is not None
            drv.write(Command(U))
        assert d.state == ("fault" if event == "fault" else "switch on disabled")
        assert [x.state for x in bench.drives[:2]] == ["operation enabled"] * 2
    for x in bench.drives:
        _no_torque_unless_enabled(x)


def test_a_drive_that_left_operation_enabled_is_not_re_enabled(bench):
    """A drive whose own quick-stop input acts, with quick stop option code 0x605A = 6 (it stays in
    quick stop active, where controlword 0x0F is transition 16 back to operation enabled): the driver
    keeps reporting the fault and never re-enables it (it sends disable voltage, 0x00, to that drive
    alone), so no torque follows even when asked for it every cycle."""
    from drivers.base import Command

    d = bench.drives[0]
    d.node.data_store.setdefault(0x605A, {})[0] = (6).to_bytes(2, "little")   # an application object: kept
    with bench.driver() as drv:
        for _ in range(5):
            drv.read()
            drv.write(Command(U))
        d.quick_stop_input(at_sync=d.syncs + 2)
        seen = 0
        deadline = time.monotonic() + 30
        while seen < 10:
            assert time.monotonic() < deadline
            m = drv.read()
            drv.write(Command(U))
            if m.fault is not None:
                seen += 1
                assert "'joint1'" in m.fault
        assert d.state != "operation enabled"
        assert drv.read().fault is not None
    for x in bench.drives:
        _no_torque_unless_enabled(x)


def test_heartbeat_consumer_time_must_exceed_two_producer_periods():
    from drivers.registry import OptionsError, parse_options

    with pytest.raises(OptionsError, match=r"heartbeat_timeout_ms = 150: must be at least twice heartbeat_ms = 100"):
        parse_options("canopen", {"heartbeat_ms": 100, "heartbeat_timeout_ms": 150})
    assert parse_options("canopen", {"heartbeat_ms": 0, "heartbeat_timeout_ms": 1}).heartbeat_ms == 0


def test_a_drive_without_0x6502_is_run_on_0x6061_alone(channel, caplog):
    b = Bench(channel, {1: {"without": (0x6502,)}})
    try:
        for d in b.drives:
            d.power_on()
        with b.driver() as drv:
            assert drv.read().fault is None and b.drives[0].state == "operation enabled"
        assert "amplifier 'joint1' (id 1) has no 0x6502 supported drive modes" in caplog.text
    finally:
        b.close()


def test_the_arm_on_a_standard_drive_and_a_standard_daq(channel):
    """The flexible arm's mapping: a standard drive (node 1) and a standard CiA 401 DAQ (node 2)
    whose factory TPDOs (digital inputs on 0x182, analogue inputs on 0x282, both event-driven) are
    replaced by the mapping's TPDO1 0x182 on every SYNC; the strains come through scaled, a DAQ
    EMCY is a fault naming the device."""
    from drivers.base import Command
    from standard_drive import StandardDaq

    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    net.NOTIFIER_CYCLE = 0.05
    net.connect()
    sniffer = can.Bus(interface="virtual", channel=channel)
    amp, daq = StandardDrive(net, 1), StandardDaq(net, 2)
    try:
        amp.power_on()
        daq.power_on()
        daq.inputs = [400, -800, 1200, 100]
        rig = load_rig("flexarm-default")
        drv = make_driver("canopen", rig, {"channel": channel, "response_timeout_ms": 100, "sdo_timeout_s": 2})
        with drv:
            ident = drv.identities["daq"]
            assert (ident["device_type"] & 0xFFFF, ident["product_code"]) == (401, 0x401)
            assert ident["disabled_pdos"] == ["TPDO2 0x282"]
            assert drv.identities["amplifier"]["disabled_pdos"] == ["RPDO2 0x301", "TPDO3 0x381", "TPDO4 0x481"]
            while sniffer.recv(0.0) is not None:
                pass
            for _ in range(10):
                m = drv.read()
                drv.write(Command(np.array([0.1])))
            assert m.fresh and m.fault is None
            assert m.y[2:5] == pytest.approx([400 * 2.5e-7, -800 * 2.5e-7, 1200 * 2.5e-7])
            assert m.y[1] == pytest.approx(100 * 0.005)
            got = set()
            while (f := sniffer.recv(0.0)) is not None:
                got.add(f.arbitration_id)
            assert got - {0x80, 0x701, 0x702} == {0x181, 0x281, 0x182, 0x201}
            daq.node.emcy.send(0x5000, 0x01)
            deadline = time.monotonic() + 30
            while (m := drv.read()).fault is None:
                assert time.monotonic() < deadline
            assert "device 'daq' (id 2): EMCY 0x5000 device hardware" in m.fault
        _no_torque_unless_enabled(amp)
    finally:
        amp.power_off()
        daq.power_off()
        net.disconnect()
        sniffer.shutdown()


@pytest.mark.parametrize("mode", [4, 8])
def test_the_mode_comes_from_the_sdo_list(bench, tmp_path: Path, mode):
    """0x6060 in a node's sdo list chooses the mode: profile torque (4) runs, confirmed by 0x6061;
    a mode that is not a torque mode (8, cyclic synchronous position) is refused before anything."""
    from drivers.base import Command

    head, tail = default_map_path().read_text(encoding="utf-8").split("[scara.nodes.joint1]", 1)
    tail = tail.replace('{ object = 0x6060, subindex = 0, type = "i8", value = 10 }',
                        f'{{ object = 0x6060, subindex = 0, type = "i8", value = {mode} }}', 1)
    (tmp_path / "map.toml").write_text(head + "[scara.nodes.joint1]" + tail, encoding="utf-8")
    drv = bench.driver(map_file=str(tmp_path / "map.toml"))
    if mode == 8:
        with pytest.raises(DriverError, match=r"'joint1' \(id 1\): 0x6060 = 8 in the mapping's sdo list: the driver "
                                              r"commands torque, so the mode must be one of 4 \(profile torque\), "
                                              r"10 \(cyclic synchronous torque\)"):
            drv.open()
        return
    with drv:
        assert [d._mode() for d in bench.drives] == [4, 10, 10]
        for _ in range(5):
            drv.read()
            drv.write(Command(U))
        assert drv.read().fault is None and bench.drives[0].torque == RAW
