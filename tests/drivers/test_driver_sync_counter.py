"""The SYNC counter (CiA 301 0x1019): the mapping key, the 1-byte SYNC, and the data age from the
counter a TPDO echoes — exact after a skipped answer, one cycle old for a late device."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from drivers import canopen_map as cm
from drivers.registry import make_driver
from plant.errors import InputError
from plant.rig import load_rig

from drvhelp import check_late_replies_one_cycle_old
from plant.tomlio import dumps_toml

ARM = load_rig("flexarm-default")


def _doc(counter=240, echo=True):
    doc = tomllib.loads(cm.default_map_path().read_text())
    doc["sync"]["counter"] = counter
    if echo:   # every TPDO echoes the counter of the SYNC it answers (a vendor object, 0x2019 here)
        nodes = doc["flexible_arm"]["nodes"]
        sc = {"object": 0x2019, "subindex": 0, "type": "u8", "signal": "sync_counter"}
        for p in nodes["amplifier"]["tpdo"]:
            p["entries"].append(dict(sc))
        daq = nodes["daq"]["tpdo"][0]["entries"]
        nodes["daq"]["tpdo"] = [{"number": 1, "cob_id": 0x182, "entries": daq[:3] + [dict(sc)]},
                                {"number": 2, "cob_id": 0x282, "entries": daq[3:] + [dict(sc)]}]
    return doc


@pytest.fixture
def echo_map(tmp_path):
    p = tmp_path / "counter.toml"
    p.write_text(dumps_toml(_doc()))
    return str(p)


@pytest.mark.parametrize("value", [1, 241, -1, True, "240", 2.5])
def test_counter_must_be_0_or_2_to_240(value):
    doc = _doc(echo=False)
    doc["sync"]["counter"] = value
    with pytest.raises(InputError, match=r"sync.counter = .*must be 0 .* \[2, 240\]"):
        cm.parse_map(doc, "flexible_arm")


def test_an_echo_needs_the_counter():
    with pytest.raises(InputError, match="sync_counter is mapped .*amplifier TPDO 0x181.*set \\[sync\\] counter"):
        cm.parse_map(_doc(counter=0), "flexible_arm")


def test_the_counter_makes_the_sync_one_byte_longer():
    plain, counted = cm.parse_map(_doc(0, echo=False), "flexible_arm"), cm.parse_map(_doc(240, echo=False),
                                                                                    "flexible_arm")
    assert counted.sync_counter == 240 and plain.sync_counter == 0
    assert cm.cycle_bits(counted)[1] - cm.cycle_bits(plain)[1] == cm.frame_bits(1) - cm.frame_bits(0)


def _driver(map_file, **emu):
    return make_driver("canopen", ARM, {"map_file": map_file, "response_timeout_ms": 100, "sdo_timeout_s": 5,
                                        "emulator": {"noise": False, **emu}})


def test_counter_is_configured_and_wraps(echo_map):
    with _driver(echo_map) as drv:
        assert drv.emulator.raw("amplifier", 0x1019) == 240 and drv.emulator.raw("daq", 0x1019) == 240
        ages = [drv.read().age for _ in range(300)]   # past the overflow: 240 → 1
        assert ages == [0] * 300 and drv.health().ok
        assert drv.aux("amplifier.sync_counter") == drv.aux("daq.sync_counter") == (300 + 1) % 240


@pytest.mark.parametrize("echo,after", [(True, 0), (False, 1)])
def test_after_a_skipped_answer_the_next_is_fresh_again(tmp_path, echo, after):
    """With the echo each frame says which SYNC it answers: after one skipped answer the next is
    fresh. Counting alone (no echo) calls every later frame one cycle old — wrong on the safe side."""
    p = tmp_path / "map.toml"
    p.write_text(dumps_toml(_doc(240, echo=echo)))
    with _driver(str(p)) as drv:
        assert drv.read().fresh
        drv.emulator.silence()
        m = drv.read()
        assert not m.fresh and m.age == 1
        drv.emulator.silence(False)
        ages = [drv.read().age for _ in range(5)]
        assert ages == [after] * 5


def test_a_device_expecting_another_sync_length_says_so(tmp_path):
    """The DAQ's 0x1019 set back to 0 (no counter) while the SYNC carries one: it sends EMCY 0x8240
    (CiA 301: unexpected SYNC data length), and the driver reports the fault naming the device."""
    doc = _doc(240, echo=False)
    doc["flexible_arm"]["nodes"]["daq"]["sdo"] = [{"object": 0x1019, "subindex": 0, "type": "u8", "value": 0}]
    p = tmp_path / "map.toml"
    p.write_text(dumps_toml(doc))
    with _driver(str(p)) as drv:
        m = drv.read()
        assert m.fault is not None and "device 'daq' (id 2): EMCY 0x8240 unexpected SYNC data length" in m.fault


def test_late_replies_are_one_cycle_old_by_the_counter(echo_map):
    """A device answering 150 ms after each SYNC while the driver waits 100 ms: each frame carries the
    previous SYNC's counter, so its data is one cycle old (exactly, whatever this thread's timing),
    unless the read itself lasted past the reply (then the frame may be this SYNC's: fresh)."""
    with _driver(echo_map, reply_delay_ms=150) as drv:
        check_late_replies_one_cycle_old(drv, ARM)


class _Zero:
    def step(self, y, r):
        return np.zeros(1)
