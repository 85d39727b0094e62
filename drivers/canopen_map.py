"""CANopen object mapping and byte packing: a pure codec, no bus, no threads.

Everything the ``canopen`` driver and the device emulator put on the wire is
packed and unpacked here, so it can be property-tested on its own
(``tests/drivers/test_canopen_map.py``).

Terms (CiA 301 / 402 / 401):

* a *PDO* is one CAN frame of ≤ 8 data bytes holding mapped objects back to
  back, little-endian; TPDOs are sent by a device, RPDOs received by it;
* an *entry* maps one object (index, subindex) of a given integer type to a
  *signal* of the rig, with ``physical = raw · scale + offset`` (SI units);
* the mapping parameter of a PDO (0x1600+n / 0x1A00+n, subindex ≥ 1) holds
  ``index << 16 | subindex << 8 | bit length`` per entry.

Raw values are rounded to the nearest integer and saturate at the type's range
(as an ADC or a torque command register does), so ``decode(encode(v))`` is v to
within half a scale step whenever v is in range.

The mapping file (``drivers/canopen_map.toml``, user-editable) is parsed by
:func:`parse_map`; the wiring and scaling it describes are documented in
``docs/canopen.md``.
"""

from __future__ import annotations

import math
import struct
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, MutableSequence, Sequence

from plant.errors import InputError

#: type name → (struct code, bits, min, max)
TYPES: dict[str, tuple[str, int, int, int]] = {
    "u8": ("B", 8, 0, 2**8 - 1), "i8": ("b", 8, -(2**7), 2**7 - 1),
    "u16": ("H", 16, 0, 2**16 - 1), "i16": ("h", 16, -(2**15), 2**15 - 1),
    "u32": ("I", 32, 0, 2**32 - 1), "i32": ("i", 32, -(2**31), 2**31 - 1),
}
#: CiA 301 object-dictionary data type codes (for building object dictionaries)
OD_TYPE_CODES = {"i8": 0x2, "i16": 0x3, "i32": 0x4, "u8": 0x5, "u16": 0x6, "u32": 0x7}

# NMT command specifiers (CiA 301 §7.2.8.3.1)
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x01, 0x02, 0x80, 0x81, 0x82

# CiA 402 controlword commands (§6.3.1) and the modes of operation used here
CW_DISABLE_VOLTAGE, CW_QUICK_STOP, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION = 0x00, 0x02, 0x06, 0x07, 0x0F
CW_FAULT_RESET = 0x80
MODE_CYCLIC_SYNC_TORQUE = 10

# Statusword patterns: (mask, value, state) per CiA 402 table 30
_SW_STATES = (
    (0x4F, 0x00, "not ready to switch on"),
    (0x4F, 0x40, "switch on disabled"),
    (0x6F, 0x21, "ready to switch on"),
    (0x6F, 0x23, "switched on"),
    (0x6F, 0x27, "operation enabled"),
    (0x6F, 0x07, "quick stop active"),
    (0x4F, 0x0F, "fault reaction active"),
    (0x4F, 0x08, "fault"),
)
#: Statusword a device reports in each state (the canonical bit pattern)
STATUSWORD = {state: value for _, value, state in _SW_STATES}


def statusword_state(sw: int) -> str:
    """CiA 402 state named by a statusword."""
    for mask, value, state in _SW_STATES:
        if sw & mask == value:
            return state
    return "unknown"


def nmt_frame(command: int, node_id: int = 0) -> bytes:
    """NMT command frame data (COB-ID 0); node 0 addresses every node."""
    return bytes((command, node_id))


# --------------------------------------------------------------------------- entries and PDOs
@dataclass(frozen=True)
class Entry:
    """One mapped object: ``physical = raw · scale + offset``."""

    index: int
    subindex: int
    type: str
    signal: str
    scale: float = 1.0
    offset: float = 0.0

    @property
    def bits(self) -> int:
        return TYPES[self.type][1]

    def to_raw(self, value: float) -> int:
        """Nearest raw integer to a physical value, saturated at the type's range (NaN → 0)."""
        _, _, lo, hi = TYPES[self.type]
        r = (value - self.offset) / self.scale
        if r != r:
            return 0
        if r >= hi:
            return hi
        if r <= lo:
            return lo
        return int(math.floor(r + 0.5))

    def from_raw(self, raw: int) -> float:
        return raw * self.scale + self.offset


def mapping_value(index: int, subindex: int, bits: int) -> int:
    """The u32 a PDO mapping parameter holds for one entry."""
    return (index & 0xFFFF) << 16 | (subindex & 0xFF) << 8 | (bits & 0xFF)


def parse_mapping_value(v: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a PDO mapping parameter value."""
    return (v >> 16) & 0xFFFF, (v >> 8) & 0xFF, v & 0xFF


class Pdo:
    """A PDO layout: COB-ID and entries, with a precompiled struct.

    ``encode``/``decode`` work on preallocated buffers so the loop's hot path
    allocates nothing but python-can's frame copy.
    """

    __slots__ = ("cob_id", "entries", "number", "_struct", "size", "_scale", "_offset", "_lo", "_hi")

    def __init__(self, cob_id: int, entries: Sequence[Entry], number: int = 1):
        self.cob_id, self.entries, self.number = cob_id, tuple(entries), number
        self._struct = struct.Struct("<" + "".join(TYPES[e.type][0] for e in self.entries))
        self.size = self._struct.size
        if self.size > 8:
            raise ValueError(f"PDO 0x{cob_id:03X}: {self.size} bytes of mapped objects; a CAN frame holds 8")
        self._scale = tuple(e.scale for e in self.entries)
        self._offset = tuple(e.offset for e in self.entries)

    def __repr__(self) -> str:
        return f"Pdo(0x{self.cob_id:03X}, {[e.signal for e in self.entries]})"

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(e.signal for e in self.entries)

    def encode_raw(self, raws: Sequence[int], out: bytearray) -> None:
        self._struct.pack_into(out, 0, *raws)

    def encode(self, values: Sequence[float], out: bytearray) -> None:
        """Pack physical values (one per entry, in entry order) into ``out`` (≥ size bytes)."""
        self._struct.pack_into(out, 0, *[e.to_raw(v) for e, v in zip(self.entries, values)])

    def decode_raw(self, data: bytes | bytearray | memoryview) -> tuple[int, ...]:
        return self._struct.unpack_from(data, 0)

    def decode_into(self, data: bytes | bytearray | memoryview, out: MutableSequence[float],
                    slots: Sequence[int]) -> None:
        """Unpack ``data`` and store entry i's physical value at ``out[slots[i]]`` (slot −1: skip)."""
        raws = self._struct.unpack_from(data, 0)
        sc, of = self._scale, self._offset
        for i in range(len(raws)):
            s = slots[i]
            if s >= 0:
                out[s] = raws[i] * sc[i] + of[i]

    def decode(self, data: bytes | bytearray | memoryview) -> dict[str, float]:
        """Signal → physical value (convenience; allocates)."""
        return {e.signal: e.from_raw(r) for e, r in zip(self.entries, self.decode_raw(data))}

    def mapping_values(self) -> list[int]:
        return [mapping_value(e.index, e.subindex, e.bits) for e in self.entries]


# --------------------------------------------------------------------------- the mapping file
@dataclass(frozen=True)
class SdoWrite:
    index: int
    subindex: int
    type: str
    value: int


@dataclass(frozen=True)
class NodeMap:
    """One device on the bus."""

    name: str
    node_id: int
    profile: str                # "cia402" (amplifier) or "cia401" (I/O, DAQ)
    rpdos: tuple[Pdo, ...]      # server → device, applied on the next SYNC
    tpdos: tuple[Pdo, ...]      # device → server, sent on every SYNC
    sdo: tuple[SdoWrite, ...]   # written once at start-up, in order
    vendor_id: int | None = None     # expected 0x1018:01 (None: not checked)
    product_code: int | None = None  # expected 0x1018:02 (None: not checked)


@dataclass(frozen=True)
class CanMap:
    sync_cob_id: int
    configure_pdos: bool        # write the PDO parameters to the devices at start-up
    nodes: tuple[NodeMap, ...]  # for one rig kind
    sync_counter: int = 0       # SYNC counter overflow value 0x1019 (0: SYNC without a counter; 2..240)

    def node(self, name: str) -> NodeMap:
        return next(n for n in self.nodes if n.name == name)


#: Signals a mapping must provide for each rig kind (inputs, outputs); gauges beyond 3 extend eps*.
def required_signals(kind: str, n_gauges: int = 3) -> tuple[tuple[str, ...], tuple[str, ...]]:
    if kind == "flexible_arm":
        return ("torque",), ("theta", "theta_dot") + tuple(f"eps{k + 1}" for k in range(n_gauges))
    return ("tau1", "tau2", "f3"), ("theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")


#: Per-node signals the driver handles itself (not rig channels). ``sync_counter``: an object the
#: device fills with the counter of the SYNC a TPDO answers (needs ``[sync] counter``; docs/canopen.md).
NODE_SIGNALS = ("controlword", "statusword", "sync_counter")


def _fail(key: str, value: Any, rule: str, source: str | None) -> InputError:
    where = f"{source}: " if source else ""
    return InputError(f"{where}{key} = {value!r}: {rule}")


def _int(tab: Mapping[str, Any], key: str, path: str, lo: int, hi: int, source: str | None,
         default: Any = ...) -> int:
    v = tab.get(key, default)
    if v is ...:
        raise InputError(f"{source + ': ' if source else ''}{path}.{key}: missing; must be an integer in [{lo}, {hi}]")
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _fail(f"{path}.{key}", v, f"must be an integer in [{lo}, {hi}]", source)
    return v


def _entries(items: Any, path: str, source: str | None) -> list[Entry]:
    if not isinstance(items, list) or not items:
        raise _fail(f"{path}.entries", items, "must be a non-empty list of {object, subindex, type, signal, scale}", source)
    out = []
    for i, it in enumerate(items):
        p = f"{path}.entries[{i}]"
        if not isinstance(it, Mapping):
            raise _fail(p, it, "must be an inline table", source)
        unknown = set(it) - {"object", "subindex", "type", "signal", "scale", "offset"}
        if unknown:
            raise _fail(p, sorted(unknown), "unknown keys; allowed: object, subindex, type, signal, scale, offset", source)
        typ = it.get("type")
        if typ not in TYPES:
            raise _fail(f"{p}.type", typ, f"must be one of {', '.join(TYPES)}", source)
        sig = it.get("signal")
        if not isinstance(sig, str) or not sig:
            raise _fail(f"{p}.signal", sig, "must be a signal name (e.g. 'theta', 'torque', 'statusword')", source)
        scale, offset = it.get("scale", 1.0), it.get("offset", 0.0)
        for k, v in (("scale", scale), ("offset", offset)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (k == "scale" and v == 0):
                raise _fail(f"{p}.{k}", v, "must be a finite number" + (", not 0" if k == "scale" else ""), source)
        out.append(Entry(_int(it, "object", p, 0x1000, 0xFFFF, source), _int(it, "subindex", p, 0, 0xFF, source, 0),
                         typ, sig, float(scale), float(offset)))
    return out


def _pdos(items: Any, path: str, source: str | None) -> list[Pdo]:
    if items is None:
        return []
    if not isinstance(items, list):
        raise _fail(path, items, "must be an array of tables [[...]]", source)
    out = []
    for i, it in enumerate(items):
        p = f"{path}[{i}]"
        if not isinstance(it, Mapping):
            raise _fail(p, it, "must be a table", source)
        ents = _entries(it.get("entries"), p, source)
        try:
            out.append(Pdo(_int(it, "cob_id", p, 0x181, 0x57F, source), ents, _int(it, "number", p, 1, 512, source, i + 1)))
        except ValueError as exc:
            raise _fail(f"{p}.entries", [e.signal for e in ents], str(exc), source) from None
    return out


def parse_map(doc: Mapping[str, Any], kind: str, n_gauges: int = 3, source: str | None = None) -> CanMap:
    """Validate a mapping document (parsed TOML) for one rig kind.

    Raises :class:`~plant.errors.InputError` naming the key, the value and the rule.
    """
    sync = doc.get("sync", {})
    sync_id = _int(sync, "cob_id", "sync", 0x001, 0x7FF, source, 0x080)
    configure = sync.get("configure_pdos", True)
    counter = sync.get("counter", 0)
    if isinstance(counter, bool) or not isinstance(counter, int) or not (counter == 0 or 2 <= counter <= 240):
        raise _fail("sync.counter", counter, "must be 0 (SYNC without a counter) or an integer in [2, 240] "
                    "(CiA 301 0x1019, the SYNC counter overflow value)", source)
    sect = doc.get(kind)
    if not isinstance(sect, Mapping) or not isinstance(sect.get("nodes"), Mapping) or not sect["nodes"]:
        raise _fail(f"{kind}.nodes", None if not isinstance(sect, Mapping) else sect.get("nodes"),
                    f"the map needs a [{kind}.nodes.<name>] table per device", source)
    nodes, cob_ids, ids = [], {sync_id: "sync"}, set()
    for name, nd in sect["nodes"].items():
        p = f"{kind}.nodes.{name}"
        if not isinstance(nd, Mapping):
            raise _fail(p, nd, "must be a table", source)
        nid = _int(nd, "node_id", p, 1, 127, source)
        if nid in ids:
            raise _fail(f"{p}.node_id", nid, "used by another node", source)
        ids.add(nid)
        prof = nd.get("profile")
        if prof not in ("cia402", "cia401"):
            raise _fail(f"{p}.profile", prof, "must be 'cia402' (amplifier) or 'cia401' (DAQ)", source)
        sdo = []
        for i, w in enumerate(nd.get("sdo", [])):
            q = f"{p}.sdo[{i}]"
            if not isinstance(w, Mapping) or w.get("type") not in TYPES:
                raise _fail(q, w, f"must be {{object, subindex, type, value}} with type one of {', '.join(TYPES)}", source)
            _, _, lo, hi = TYPES[w["type"]]
            sdo.append(SdoWrite(_int(w, "object", q, 0x1000, 0xFFFF, source), _int(w, "subindex", q, 0, 0xFF, source, 0),
                                w["type"], _int(w, "value", q, lo, hi, source)))
        rp, tp = _pdos(nd.get("rpdo"), f"{p}.rpdo", source), _pdos(nd.get("tpdo"), f"{p}.tpdo", source)
        for pdo in rp + tp:
            if pdo.cob_id in cob_ids:
                raise _fail(p, f"0x{pdo.cob_id:03X}", f"COB-ID already used by {cob_ids[pdo.cob_id]}", source)
            cob_ids[pdo.cob_id] = name
        ident = {k: _int(nd, k, p, 0, 2**32 - 1, source) if k in nd else None for k in ("vendor_id", "product_code")}
        nodes.append(NodeMap(name, nid, prof, tuple(rp), tuple(tp), tuple(sdo), **ident))
    inputs, outputs = required_signals(kind, n_gauges)
    seen_in = [e.signal for n in nodes for pdo in n.rpdos for e in pdo.entries if e.signal not in NODE_SIGNALS]
    seen_out = [e.signal for n in nodes for pdo in n.tpdos for e in pdo.entries if e.signal not in NODE_SIGNALS]
    for sig, seen, where in [(s, seen_in, "an RPDO") for s in inputs] + [(s, seen_out, "a TPDO") for s in outputs]:
        if seen.count(sig) != 1:
            raise _fail(f"{kind}.nodes", sig, f"signal must be mapped exactly once in {where} "
                        f"(found {seen.count(sig)} times)", source)
    echo = [f"{n.name} TPDO 0x{p.cob_id:03X}" for n in nodes for p in n.tpdos
            if any(e.signal == "sync_counter" for e in p.entries)]
    if echo and not counter:
        raise _fail("sync.counter", counter, f"sync_counter is mapped ({', '.join(echo)}) but the SYNC carries no "
                    "counter: set [sync] counter (2..240)", source)
    return CanMap(sync_id, bool(configure), tuple(nodes), counter)


def default_map_path() -> Path:
    return Path(str(resources.files("drivers").joinpath("canopen_map.toml")))


def load_map(path: str | Path | None, kind: str, n_gauges: int = 3) -> CanMap:
    """Read and validate a mapping file (None: the built-in ``drivers/canopen_map.toml``)."""
    p = Path(path) if path else default_map_path()
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"map_file = {str(p)!r}: cannot be read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"map_file = {str(p)!r}: is not valid TOML: {exc}") from None
    return parse_map(doc, kind, n_gauges, source=str(p))


# --------------------------------------------------------------------------- bus load
def frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Worst-case bits of one CAN 2.0 data frame with ``n_bytes`` data bytes, stuff bits included.

    Base frame: 47 bits of overhead + 8·n data bits, of which the 34 + 8·n bits from
    SOF to CRC can carry a stuff bit every 4 bits (extended frame: 67 overhead, 54 + 8·n
    stuffable). 8 bytes: 135 bits (base), 160 (extended)."""
    over, stuffable = (67, 54) if extended else (47, 34)
    return over + 8 * n_bytes + (stuffable + 8 * n_bytes - 1) // 4


def cycle_bits(m: CanMap) -> tuple[int, int]:
    """(frames, worst-case bits) the cyclic traffic of one period puts on the bus:
    the SYNC (1 byte with a counter), every RPDO and every TPDO."""
    sizes = [1 if m.sync_counter else 0] + [p.size for n in m.nodes for p in n.rpdos + n.tpdos]
    return len(sizes), sum(frame_bits(b) for b in sizes)


def check_bus_load(m: CanMap, bitrate: int, period: float, limit: float = 1.0) -> float:
    """Fraction of the period the cyclic frames occupy at ``bitrate``; raises
    :class:`~plant.errors.InputError` when it exceeds ``limit``."""
    frames, bits = cycle_bits(m)
    load = bits / (bitrate * period)
    if load > limit:
        raise InputError(f"bitrate = {bitrate}: the bus is too slow: {frames} frames per cycle ({bits} bits worst "
                         f"case, with stuffing) take {bits / bitrate * 1e3:.3g} ms at {bitrate} bit/s, the period is "
                         f"{period * 1e3:.3g} ms ({load:.0%} of it; at most {limit:.0%}). Raise the bit rate, lower "
                         "the rig's sampling rate or map fewer/shorter PDOs")
    return load

