"""The CANopen codec: hypothesis round trips, mapping parameters, the mapping file."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import canopen_map as cm
from plant.errors import InputError

TYPES = list(cm.TYPES)


@st.composite
def entries(draw, max_bytes=8):
    out, size = [], 0
    for i in range(draw(st.integers(1, 8))):
        t = draw(st.sampled_from(TYPES))
        b = cm.TYPES[t][1] // 8
        if size + b > max_bytes:
            break
        size += b
        scale = draw(st.floats(1e-9, 1e3, allow_nan=False)) * draw(st.sampled_from([1, -1]))
        offset = draw(st.floats(-10, 10, allow_nan=False))
        out.append(cm.Entry(draw(st.integers(0x1000, 0xFFFF)), draw(st.integers(0, 255)), t, f"s{i}", scale, offset))
    return out


@given(entries(), st.data())
def test_raw_round_trip(ents, data):
    pdo = cm.Pdo(0x181, ents)
    raws = [data.draw(st.integers(cm.TYPES[e.type][2], cm.TYPES[e.type][3])) for e in ents]
    buf = bytearray(8)
    pdo.encode_raw(raws, buf)
    assert list(pdo.decode_raw(buf)) == raws


@given(entries(), st.binary(min_size=8, max_size=8))
def test_bytes_round_trip(ents, blob):
    pdo = cm.Pdo(0x181, ents)
    buf = bytearray(8)
    pdo.encode_raw(pdo.decode_raw(blob), buf)
    assert bytes(buf[:pdo.size]) == blob[:pdo.size]


@given(entries(), st.data())
def test_physical_round_trip_within_half_a_step(ents, data):
    pdo = cm.Pdo(0x181, ents)
    values = []
    for e in ents:
        _, _, lo, hi = cm.TYPES[e.type]
        a, b = sorted((e.from_raw(lo), e.from_raw(hi)))
        values.append(data.draw(st.floats(a, b, allow_nan=False)))
    buf = bytearray(8)
    pdo.encode(values, buf)
    slots = list(range(len(ents)))
    out = [0.0] * len(ents)
    pdo.decode_into(buf, out, slots)
    for e, v, w in zip(ents, values, out):
        assert abs(w - v) <= abs(e.scale) / 2 * (1 + 1e-9) + 1e-12 * max(1.0, abs(v))
    assert pdo.decode(buf) == {e.signal: w for e, w in zip(ents, out)}


@given(st.sampled_from(TYPES), st.floats(allow_nan=True, allow_infinity=True))
def test_saturation_never_overflows(t, v):
    e = cm.Entry(0x6071, 0, t, "torque", 0.001)
    raw = e.to_raw(v)
    _, _, lo, hi = cm.TYPES[t]
    assert lo <= raw <= hi
    if math.isnan(v):
        assert raw == 0
    elif v >= e.from_raw(hi):
        assert raw == hi
    elif v <= e.from_raw(lo):
        assert raw == lo


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.sampled_from([8, 16, 32]))
def test_mapping_value_round_trip(index, sub, bits):
    v = cm.mapping_value(index, sub, bits)
    assert 0 <= v < 2**32
    assert cm.parse_mapping_value(v) == (index, sub, bits)


def test_mapping_value_of_cia402_torque():
    assert cm.mapping_value(0x6071, 0, 16) == 0x60710010


@pytest.mark.parametrize("sw,state", [(0x0040, "switch on disabled"), (0x0021, "ready to switch on"),
                                      (0x0023, "switched on"), (0x0027, "operation enabled"),
                                      (0x0007, "quick stop active"), (0x0008, "fault"),
                                      (0x0237, "operation enabled"), (0x1628, "fault")])
def test_statusword_states(sw, state):
    assert cm.statusword_state(sw) == state


def test_pdo_larger_than_a_frame_is_refused():
    with pytest.raises(ValueError, match="8"):
        cm.Pdo(0x181, [cm.Entry(0x6064, 0, "i32", "a"), cm.Entry(0x606C, 0, "i32", "b"),
                       cm.Entry(0x6041, 0, "u16", "c")])


@pytest.mark.parametrize("kind", ["flexible_arm", "scara"])
def test_builtin_map_parses(kind):
    m = cm.load_map(None, kind)
    inputs, outputs = cm.required_signals(kind)
    mapped = {e.signal for n in m.nodes for p in n.tpdos + n.rpdos for e in p.entries}
    assert set(inputs) | set(outputs) <= mapped
    assert m.sync_cob_id == 0x80


def test_builtin_arm_map_matches_the_issue():
    """CiA 402 objects for the amplifier; the DAQ's strains and tachometer in one TPDO."""
    m = cm.load_map(None, "flexible_arm")
    amp, daq = m.node("amplifier"), m.node("daq")
    objs = {(e.index, e.signal) for p in amp.rpdos + amp.tpdos for e in p.entries}
    assert {(0x6071, "torque"), (0x6064, "theta"), (0x606C, "motor_velocity"), (0x6040, "controlword"),
            (0x6041, "statusword")} <= objs
    assert [p.signals for p in daq.tpdos] == [("eps1", "eps2", "eps3", "theta_dot")]
    assert any(w.index == 0x6060 and w.value == cm.MODE_CYCLIC_SYNC_TORQUE for w in amp.sdo)


def _doc():
    return tomllib.loads(cm.default_map_path().read_text())


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d["flexible_arm"]["nodes"]["daq"].update(node_id=1), "node_id"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0].update(cob_id=0x181), "COB-ID"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"].pop(), "theta_dot"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"][0].update(type="f32"), "type"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"][0].update(scale=0), "scale"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"][0].update(gain=2), "unknown keys"),
    (lambda d: d["flexible_arm"]["nodes"]["amplifier"].update(profile="cia999"), "profile"),
    (lambda d: d["flexible_arm"]["nodes"]["amplifier"].update(vendor_id=-1),
     r"flexible_arm.nodes.amplifier.vendor_id = -1: must be an integer in \[0, 4294967295\]"),
    (lambda d: d["flexible_arm"]["nodes"]["amplifier"].update(product_code="x"), "product_code"),
    (lambda d: d["flexible_arm"]["nodes"]["daq"]["tpdo"][0]["entries"].append(
        {"object": 0x6401, "subindex": 5, "type": "i16", "signal": "eps4"}), "8"),
])
def test_bad_maps_name_the_key(edit, needle):
    d = _doc()
    edit(d)
    with pytest.raises(InputError, match=needle):
        cm.parse_map(d, "flexible_arm", source="my_map.toml")


def test_unreadable_map_file(tmp_path):
    with pytest.raises(InputError, match="cannot be read"):
        cm.load_map(tmp_path / "missing.toml", "flexible_arm")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sync\n")
    with pytest.raises(InputError, match="not valid TOML"):
        cm.load_map(bad, "flexible_arm")


def test_frame_bits_worst_case():
    """CAN 2.0 base frame: 47 overhead bits + 8n, stuff bits over SOF..CRC (34 + 8n bits) at most
    one per 4 after the first: 8 bytes → 111 + 24 = 135 bits; an empty SYNC → 47 + 8 = 55."""
    assert cm.frame_bits(8) == 135 and cm.frame_bits(0) == 55
    assert cm.frame_bits(8, extended=True) == 160


def test_bus_too_slow_is_refused_with_the_numbers():
    m = cm.load_map(None, "scara")
    frames, bits = cm.cycle_bits(m)
    assert frames == 1 + 3 + 6
    assert cm.check_bus_load(m, 1_000_000, 1e-3) == pytest.approx(bits / 1000)
    with pytest.raises(InputError, match=r"bitrate = 500000: the bus is too slow: 10 frames per cycle"):
        cm.check_bus_load(m, 500_000, 1e-3)


def test_driver_check_refuses_a_slow_bus():
    from drivers.registry import check_driver
    from plant.rig import load_rig

    with pytest.raises(InputError, match="too slow"):
        check_driver("canopen", load_rig("chula2-default"), {"bitrate": 250_000})
    check_driver("canopen", load_rig("chula2-default"), {"bitrate": 1_000_000})


def test_identity_expectations_are_read():
    d = _doc()
    d["flexible_arm"]["nodes"]["amplifier"].update(vendor_id=0x9A, product_code=0x30924)
    m = cm.parse_map(d, "flexible_arm")
    assert (m.node("amplifier").vendor_id, m.node("amplifier").product_code) == (0x9A, 0x30924)
    assert (m.node("daq").vendor_id, m.node("daq").product_code) == (None, None)
