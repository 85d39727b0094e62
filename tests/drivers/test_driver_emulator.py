"""The device emulator and the canopen driver's acyclic side: CiA 402 enable, SDO-configured
PDOs, fault injection, the ``armlab emulate-can`` command."""

from __future__ import annotations

import threading
import time
import tomllib

import numpy as np
import pytest

from drivers import canopen_map as cm
from drivers.base import Command
from drivers.canopen import CanopenDriver
from drivers.emulator import CanEmulator
from drivers.registry import make_driver
from plant.rig import load_rig

from drvhelp import Zero, check_late_replies_one_cycle_old

ARM = load_rig("flexarm-default")


def test_amplifier_is_enabled_in_cyclic_synchronous_torque(channel):
    drv = make_driver("canopen", ARM, {"channel": channel, "emulator": {}, "response_timeout_ms": 50})
    with drv:
        emu = drv.emulator
        assert emu.device_state("amplifier") == "operation enabled"
        assert emu.raw("amplifier", 0x6060) == cm.MODE_CYCLIC_SYNC_TORQUE and emu.raw("amplifier", 0x6076) == 1096
        drv.read()
        drv.write(Command(np.array([0.3])))
        drv.read()
        assert emu.commands()[-1][1:] == ("torque", pytest.approx(0.3, abs=0.0006))
        assert cm.statusword_state(int(drv.aux("amplifier.statusword"))) == "operation enabled"
        # close: zero torque applied, then the amplifier is shut down (asked before the emulator stops)
        drv._emu = None
        drv.close()
        assert emu.commands()[-1][1:] == ("torque", 0.0)
        assert emu.device_state("amplifier") == "ready to switch on"
        emu.stop()


def test_disabled_amplifier_produces_no_torque(channel):
    """Torque commands to an amplifier that was never enabled (controlword 0) move nothing."""
    import can

    emu = CanEmulator(ARM, {"interface": "virtual", "channel": channel}, noise=False).start()
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        bus.send(can.Message(arbitration_id=0, data=cm.nmt_frame(cm.NMT_START), is_extended_id=False))
        rpdo = bytearray(4)
        cm.load_map(None, "flexible_arm").node("amplifier").rpdos[0].encode([0, 2.0], rpdo)
        for _ in range(50):
            bus.send(can.Message(arbitration_id=0x201, data=rpdo, is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        deadline = time.monotonic() + 5
        while emu.syncs < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.syncs == 50 and emu.commands[-1][1:] == ("torque", pytest.approx(2.0, abs=0.001))
        assert emu.device_state("amplifier") == "switch on disabled"
        assert emu.stepper.true_outputs()[0] == 0.0
    finally:
        bus.shutdown()
        emu.stop()


def test_pdo_layout_follows_the_mapping_written_by_sdo(tmp_path, channel):
    """A user map with the DAQ channels in another order: the driver writes that mapping to the
    device, the device sends in that order, the measurement is still right."""
    doc = tomllib.loads(cm.default_map_path().read_text())
    ents = doc["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"]
    doc["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"] = ents[::-1]
    from plant.tomlio import dumps_toml

    user_map = tmp_path / "my_map.toml"
    user_map.write_text(dumps_toml(doc))
    drv = make_driver("canopen", ARM, {"channel": channel, "map_file": str(user_map), "response_timeout_ms": 50,
                                       "emulator": {"noise": False}})
    sim = make_driver("sim", ARM, {"noise": False})
    with drv, sim:
        assert drv.emulator.tpdo_signals("daq") == [["theta_dot", "eps3", "eps2", "eps1"]]
        worst = peak = 0.0
        for _ in range(100):
            a, b = sim.read().y.copy(), drv.read().y
            worst = max(worst, np.abs(a - b)[1:].max())
            peak = max(peak, abs(b[1]))
            u = Command(np.array([0.4]))
            sim.write(u)
            drv.write(u)
        # every sample agrees within the codec's quantum (theta_dot 0.005 rad/s: 0.0025 rounding), and the
        # tachometer channel, now first in the PDO, carries a signal far above that: the hub rate peaks at
        # 0.87 rad/s in 0.1 s at 0.4 N m (9.4 Hz swing of the light hub about tau*t/J_T). Not the last
        # sample: theta_dot(0.1 s) is near a zero crossing of that swing (-0.004 rad/s converged).
        assert worst < 0.003 and peak > 0.1


def test_silent_node_makes_measurements_stale(channel):
    drv = make_driver("canopen", ARM, {"channel": channel, "emulator": {}, "response_timeout_ms": 20})
    with drv:
        assert drv.read().fresh
        drv.emulator.silence()
        m = drv.read()
        assert not m.fresh and m.age == 1
        m = drv.read()
        assert not m.fresh and m.age == 2
        h = drv.health()
        assert h.state == "stale" and "amplifier" in h.detail and "daq" in h.detail
        drv.emulator.silence(False)   # two SYNC intervals without a frame: the count restarts at the next
        for _ in range(3):
            m = drv.read()
        assert m.fresh and drv.health().ok


def test_amplifier_fault_is_reported(channel):
    drv = make_driver("canopen", ARM, {"channel": channel, "emulator": {}, "response_timeout_ms": 50})
    with drv:
        drv.emulator.inject_fault("amplifier")
        m = drv.read()
        assert m.fault is not None and "amplifier" in m.fault and drv.health().state == "fault"


def test_no_device_on_the_bus_fails_to_open_with_a_message(channel):
    drv = CanopenDriver(ARM, CanopenDriver.Options(channel=channel, sdo_timeout_s=0.05, boot_timeout_s=0.2))
    with pytest.raises(Exception, match=r"no boot-up message .* within 0.2 s of NMT reset communication from "
                                        r"amplifier 'amplifier' \(id 1\), device 'daq' \(id 2\)"):
        drv.open()
    assert not drv.is_open


def test_emulate_can_command_serves_a_driver(channel):
    """``armlab emulate-can`` on a bus (here the virtual one, in a thread) answers the driver."""
    from armlab.cli import main

    t = threading.Thread(target=main, args=(["emulate-can", "--rig", "flexarm-default", "--interface", "virtual",
                                             "--channel", channel, "--duration", "1.5", "--seed", "1"],))
    t.start()
    try:
        drv = make_driver("canopen", ARM, {"channel": channel, "response_timeout_ms": 50, "sdo_timeout_s": 0.1})
        for _ in range(30):   # until the command has its devices on the bus
            try:
                drv.open()
                break
            except Exception:
                time.sleep(0.05)
        with drv:
            fresh = sum(drv.read().fresh for _ in range(50))
        assert fresh == 50
    finally:
        t.join(5)


def test_emulator_runs_in_its_own_process_and_is_reaped(channel):
    import os

    drv = make_driver("canopen", ARM, {"emulator": {}, "response_timeout_ms": 50})
    with drv:
        emu = drv.emulator
        assert emu.info["pid"] != os.getpid()
        assert sum(drv.read().fresh for _ in range(20)) == 20
    assert emu.pid is None and emu.returncode == 0


def test_late_replies_are_one_cycle_old_not_fresh_and_not_stale():
    """A device answering 150 ms after each SYNC while the driver waits 100 ms (SYNCs back to back, so
    the answer comes 50 ms into the next cycle, ± 50 ms of margin for a loaded machine): every
    sample after the first is the previous SYNC's answer (data age 1), and the watchdog does not trip."""
    drv = make_driver("canopen", ARM, {"response_timeout_ms": 100, "sdo_timeout_s": 5, "emulator": {"reply_delay_ms": 150}})
    with drv:
        check_late_replies_one_cycle_old(drv, ARM)


def test_wrong_frame_length_names_the_cob_id(tmp_path):
    """configure_pdos = false and a device whose factory TPDO1 holds only the statusword (2 bytes,
    not the 6 the mapping file expects): the driver refuses at bring-up, naming COB-ID 0x181."""
    from plant.tomlio import dumps_toml

    doc = tomllib.loads(cm.default_map_path().read_text())
    doc["sync"]["configure_pdos"] = False
    driver_map = tmp_path / "driver.toml"
    driver_map.write_text(dumps_toml(doc))
    amp = doc["flexible_arm"]["nodes"]["amplifier"]
    amp["tpdo"][0]["entries"] = amp["tpdo"][0]["entries"][:1]
    amp["tpdo"][0]["entries"].append({"object": 0x6064, "subindex": 0, "type": "i32", "signal": "theta",
                                      "scale": 1.0})
    amp["tpdo"].append({"number": 3, "cob_id": 0x381, "entries": [
        {"object": 0x6041, "subindex": 0, "type": "u16", "signal": "status_copy"}]})
    factory = tmp_path / "factory.toml"
    # the factory mapping: TPDO1 is the statusword alone (the device's own 0x1A00)
    amp["tpdo"][0]["entries"] = amp["tpdo"][0]["entries"][:1]
    amp["tpdo"][2]["entries"] = [{"object": 0x6064, "subindex": 0, "type": "i32", "signal": "theta"}]
    factory.write_text(dumps_toml(doc))
    drv = make_driver("canopen", ARM, {"map_file": str(driver_map), "response_timeout_ms": 50,
                                       "emulator": {"map_file": str(factory)}})
    with pytest.raises(Exception, match=r"0x181.*2 data byte\(s\); the mapping expects 6"):
        drv.open()
    assert not drv.is_open


@pytest.mark.parametrize("state,statusword", [("switch on disabled", 0x0040), ("quick stop active", 0x0007)])
def test_leaving_operation_enabled_stops_the_command(state, statusword):
    """STO lost (the drive drops to switch on disabled) or its quick stop: no fault bit, but no torque
    either; the driver reports it and the loop ends the experiment naming the state, zero written."""
    from server.loop import FakeClock, LoopRunner

    drv = make_driver("canopen", ARM, {"response_timeout_ms": 50, "sdo_timeout_s": 5, "emulator": {}})
    with drv:
        r = LoopRunner(drv, Zero(), ARM.sampling.period, FakeClock(), rig=ARM)
        for _ in range(5):
            assert r.run_once()
        drv.emulator.set_state("amplifier", state)
        while r.run_once():
            pass
        assert r.stop_reason == "error" and repr(state) in r.stop_detail and f"0x{statusword:04X}" in r.stop_detail
        assert drv.emulator.commands()[-1][1:] == ("torque", 0.0)
