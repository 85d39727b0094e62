"""A CiA 402 servo drive written from the standard, for testing the ``canopen`` driver against a
device that is not our emulator (``drivers/emulator.py`` is deliberately not imported).

The object dictionary is ``standard_drive.eds`` (CiA 306 format, objects of CiA 301 and CiA
402-2). The ``canopen`` library's ``LocalNode`` answers SDO from it, keeps the NMT state, sends
the heartbeat (0x1017) and the EMCYs (its ``EmcyProducer``). This module adds what a drive's
firmware does on top:

* NMT: boot-up on power-on and after *reset node* / *reset communication* (CiA 301 §7.2.8.2:
  the communication objects 0x1000-0x1FFF, and for reset node every object, return to their
  EDS defaults), then pre-operational; PDOs only in operational.
* PDO configuration checked as CiA 301 §7.5.2.35-38 asks: a COB-ID changes only while the PDO
  is not valid (bit 31), a mapping only while the PDO is not valid and its sub 0 is 0, mapped
  objects must exist, be mappable (EDS ``PDOMapping``) and writable (RPDO) or readable (TPDO),
  at most 64 bits; refusals are the standard's SDO abort codes.
* PDO transport: synchronous RPDOs (type 0-240) take effect at the next SYNC, asynchronous ones
  (254, 255) on receipt; TPDOs of type 1-240 go out every n-th SYNC, 254/255 with their event
  timer (0x18xx sub 5); an RPDO shorter than its mapping is refused with EMCY 0x8210.
* The CiA 402 state machine, from the state table of CiA 402-2 §7.3 (transitions 0-16, the
  controlword commands of table 31, the statusword of table 30 with bits 4 *voltage enabled*,
  5 *quick stop* and 9 *remote* as a drive sets them); quick stop option code 0x605A: 0-4
  end in *switch on disabled* when the stop has ended (transition 12, here at the next SYNC),
  5-8 stay in *quick stop active*, from where *enable operation* is transition 16.
* Faults: :meth:`StandardDrive.fault` is transition 13 (fault reaction active: torque off, EMCY
  with the error code, 0x603F and 0x1001 set), the next SYNC transition 14 (fault); a rising
  edge of controlword bit 7 in *fault* is transition 15 and sends the error-reset EMCY.
* Modes: 0x6060 accepts only a mode whose bit is set in 0x6502 (modes m = 1..10 are bits m-1);
  0x6061 shows it. Torque is produced only in *operation enabled* in profile torque (4) or
  cyclic synchronous torque (10). A rigid motor: velocity += torque, position += velocity / 100
  (raw units) per SYNC.

What the drive received is logged for the test (:attr:`received`, :attr:`applied`,
:attr:`sdo_writes`).
"""

from __future__ import annotations

import struct
import threading
from pathlib import Path

import canopen
from canopen.sdo import SdoAbortedError

EDS = Path(__file__).with_name("standard_drive.eds")
DAQ_EDS = Path(__file__).with_name("standard_daq.eds")

# SDO abort codes (CiA 301 §7.2.4.3.17, table 22) this drive uses
UNSUPPORTED_ACCESS, CANNOT_MAP, PDO_TOO_LONG, VALUE_RANGE = 0x06010000, 0x06040041, 0x06040042, 0x06090030

VALID = 0x80000000           # bit 31 of a PDO COB-ID: the PDO does not exist (not valid)

#: statusword per state (CiA 402-2 table 30; bit 4 voltage enabled, 5 quick stop not active, 9 remote)
STATUSWORD = {
    "not ready to switch on": 0x0000, "switch on disabled": 0x0240, "ready to switch on": 0x0231,
    "switched on": 0x0233, "operation enabled": 0x0237, "quick stop active": 0x0217,
    "fault reaction active": 0x021F, "fault": 0x0208,
}


def command(cw: int) -> str | None:
    """The device-control command of a controlword (CiA 402-2 table 31; bit 7 = 0)."""
    if cw & 0x80:
        return "fault reset"
    if not cw & 0x02:
        return "disable voltage"
    if not cw & 0x04:
        return "quick stop"
    if cw & 0x07 == 0x06:
        return "shutdown"
    return "switch on" if not cw & 0x08 else "enable operation"   # 0x07 / 0x0F (bits 0-3 set)


#: (state, command) → (next state, transition numbers), CiA 402-2 §7.3 figure 14
TRANSITIONS = {
    ("switch on disabled", "shutdown"): ("ready to switch on", "2"),
    ("ready to switch on", "switch on"): ("switched on", "3"),
    ("ready to switch on", "enable operation"): ("operation enabled", "3+4"),
    ("ready to switch on", "disable voltage"): ("switch on disabled", "7"),
    ("ready to switch on", "quick stop"): ("switch on disabled", "7"),
    ("switched on", "enable operation"): ("operation enabled", "4"),
    ("switched on", "shutdown"): ("ready to switch on", "6"),
    ("switched on", "disable voltage"): ("switch on disabled", "10"),
    ("switched on", "quick stop"): ("switch on disabled", "10"),
    ("operation enabled", "switch on"): ("switched on", "5"),
    ("operation enabled", "shutdown"): ("ready to switch on", "8"),
    ("operation enabled", "disable voltage"): ("switch on disabled", "9"),
    ("operation enabled", "quick stop"): ("quick stop active", "11"),
    ("quick stop active", "disable voltage"): ("switch on disabled", "12"),
    ("quick stop active", "enable operation"): ("operation enabled", "16"),   # quick stop option code 5-8 only
}

TORQUE_MODES = (4, 10)


class StandardDrive:
    """One drive (node ``node_id``) on a ``canopen.Network`` (connected by the caller).

    ``supported_modes`` and ``device_type`` override 0x6502 and 0x1000 (a drive that lacks
    cyclic synchronous torque, a device of another profile); ``without`` removes objects."""

    eds = EDS

    def __init__(self, network: canopen.Network, node_id: int, *, supported_modes: int | None = None,
                 device_type: int | None = None, without: tuple[int, ...] = ()):
        self.network, self.id = network, node_id
        od = canopen.import_od(str(self.eds), node_id)
        for index in without:          # an older or smaller drive: objects it does not have
            del od[index]
        self.node = canopen.LocalNode(node_id, od)
        self._fixed = {}
        if supported_modes is not None:
            self._fixed[(0x6502, 0)] = supported_modes
        if device_type is not None:
            self._fixed[(0x1000, 0)] = device_type
        self.lock = threading.RLock()
        self.state = "not ready to switch on"     # transition 0
        self.error_code = 0
        self.position = self.velocity = self.torque = 0
        self.syncs = 0
        self._cw = 0
        self._target = 0
        self._pending: dict[int, bytes] = {}      # synchronous RPDO COB-ID → data, applied at the next SYNC
        self._rpdos: dict[int, list] = {}         # COB-ID → mapped (index, sub, od)
        self._tpdos: list[tuple[int, int, list]] = []   # (COB-ID, transmission type, mapped)
        self._timers: list = []
        self._sync_cob = None
        self._dirty = False                       # a PDO parameter written while operational
        self._fault_at: dict[int, int] = {}       # SYNC number → error code (−1 enable input drops, −2 quick stop)
        #: (SYNC, state when applied, controlword, target torque) of every RPDO applied
        self.applied: list[tuple[int, str, int, int]] = []
        #: (SYNC, state, NMT state, COB-ID, {object index: value}) of every frame on an RPDO COB-ID,
        #: as it arrived (also those ignored outside NMT operational)
        self.received: list[tuple[int, str, str, int, dict[int, int]]] = []
        #: (index, sub, value bytes) of every accepted SDO write
        self.sdo_writes: list[tuple[int, int, bytes]] = []
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)         # after the library's NMT slave: its state is set

    # ---- power and NMT
    def power_on(self) -> None:
        """Initialisation done (transition 1), boot-up, pre-operational."""
        with self.lock:
            self.state = "switch on disabled"
            self.node.nmt.send_command(0x81)       # INITIALISING: the library sends the boot-up
            self.node.nmt.send_command(0x80)       # PRE-OPERATIONAL: starts the heartbeat of 0x1017

    def power_off(self) -> None:
        with self.lock:
            self._stop_pdos()
            self.node.nmt.stop_heartbeat()

    @property
    def nmt(self) -> str:
        return self.node.nmt.state

    def _on_nmt(self, can_id, data, ts) -> None:
        cmd, nid = data[0], data[1]
        if nid not in (0, self.id):
            return
        with self.lock:
            if cmd in (0x81, 0x82):
                keep = range(0x1000, 0x2000) if cmd == 0x82 else range(0x10000)
                for index in [i for i in self.node.data_store if i in keep]:
                    del self.node.data_store[index]
                if cmd == 0x81:
                    self.state, self.error_code, self._target = "switch on disabled", 0, 0
                self._stop_pdos()
                self.node.nmt.send_command(cmd)    # boot-up
                self.node.nmt.send_command(0x80)   # pre-operational, heartbeat per the restored 0x1017
            elif cmd == 0x01:
                self._start_pdos()
            else:
                self._stop_pdos()

    # ---- object dictionary
    def raw(self, index: int, sub: int = 0) -> int:
        od = self.node._find_object(index, sub)
        return od.decode_raw(self.node.get_data(index, sub))

    @property
    def statusword(self) -> int:
        return STATUSWORD[self.state]

    def _on_read(self, index, subindex, od):
        fixed = self._fixed.get((index, subindex))
        if fixed is not None:
            return fixed
        live = {0x6041: self.statusword, 0x603F: self.error_code, 0x1001: self._register(), 0x6061: self._mode(),
                0x6064: self.position, 0x606C: self.velocity, 0x6077: self.torque}
        return live.get(index)

    def _mode(self) -> int:
        data = self.node.data_store.get(0x6060, {}).get(0)
        return struct.unpack("<b", data)[0] if data else 0

    def _register(self) -> int:
        if not self.error_code:
            return 0
        bit = {0x2: 1, 0x3: 2, 0x4: 3}.get(self.error_code >> 12, 5)
        return 1 | 1 << bit

    def _on_write(self, index, subindex, od, data) -> None:
        """SDO (and PDO-free) writes, checked before the library stores them; raising
        SdoAbortedError makes the library answer with that abort code."""
        with self.lock:
            value = od.decode_raw(data)
            if 0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803:
                self._check_comm(index, subindex, value)
            elif 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
                self._check_mapping(index, subindex, value)
            elif index == 0x6060:
                modes = self.raw(0x6502) if 0x6502 in self.node.object_dictionary else 0x388
                if not 1 <= value <= 10 or not modes >> (value - 1) & 1:
                    raise SdoAbortedError(VALUE_RANGE)
            elif index == 0x6040:
                self._controlword(value)
            elif index == 0x6071:
                self._target = value
            self.sdo_writes.append((index, subindex, bytes(data)))
            if self.nmt == "OPERATIONAL" and 0x1400 <= index <= 0x1BFF:
                self._dirty = True

    def _check_comm(self, index, sub, value) -> None:
        if sub == 1:
            old = self.raw(index, 1)
            if value & 0x20000000 or (not old & VALID and (old ^ value) & 0x7FF):
                raise SdoAbortedError(VALUE_RANGE)   # 29-bit ids unsupported; bits 0-29 may not change while valid
        elif sub == 2:
            if not (value <= 240 or value in (254, 255)):
                raise SdoAbortedError(VALUE_RANGE)   # no RTR-only transmission (252, 253) here

    def _check_mapping(self, index, sub, value) -> None:
        comm = index - 0x200
        if not self.raw(comm, 1) & VALID:
            raise SdoAbortedError(UNSUPPORTED_ACCESS)   # CiA 301: first destroy the PDO (bit 31)
        if sub == 0:
            if value > 8:
                raise SdoAbortedError(VALUE_RANGE)
            bits = 0
            for k in range(1, value + 1):
                bits += self._mappable(index, self.raw(index, k))
            if bits > 64:
                raise SdoAbortedError(PDO_TOO_LONG)
        else:
            if self.raw(index, 0) != 0:
                raise SdoAbortedError(UNSUPPORTED_ACCESS)   # CiA 301: sub 0 = 0 before the entries
            if value:
                self._mappable(index, value)

    def _mappable(self, map_index: int, value: int) -> int:
        index, sub, bits = value >> 16, value >> 8 & 0xFF, value & 0xFF
        try:
            od = self.node._find_object(index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(CANNOT_MAP) from None
        rpdo = map_index < 0x1A00
        if not od.pdo_mappable or len(od) != bits or not (od.writable if rpdo else od.readable):
            raise SdoAbortedError(CANNOT_MAP)
        return bits

    # ---- CiA 402 device control
    def _controlword(self, cw: int) -> None:
        edge = cw & 0x80 and not self._cw & 0x80
        self._cw = cw
        if self.state == "fault":
            if edge:                                        # transition 15
                self.state, self.error_code = "switch on disabled", 0
                self.node.emcy.reset()
            return
        nxt = TRANSITIONS.get((self.state, command(cw)))
        if nxt is not None and not (nxt[1] == "16" and not 5 <= self.raw(0x605A) <= 8):
            self.state = nxt[0]

    def fault(self, code: int, at_sync: int | None = None) -> None:
        """Transition 13 now (``at_sync`` None) or when SYNC number ``at_sync`` arrives."""
        with self.lock:
            if at_sync is not None:
                self._fault_at[at_sync] = code
                return
            self._go_fault(code)

    def lose_enable(self, at_sync: int) -> None:
        """At SYNC number ``at_sync`` the drive's own enable input (e.g. safe torque off) drops:
        voltage off, *switch on disabled* without a controlword, no fault."""
        with self.lock:
            self._fault_at[at_sync] = -1

    def quick_stop_input(self, at_sync: int) -> None:
        """At SYNC number ``at_sync`` the drive's own quick-stop input acts: transition 11 without a
        controlword; with quick stop option code 0x605A = 5-8 the drive stays in *quick stop
        active*, where controlword *enable operation* is transition 16 (back to operation enabled)."""
        with self.lock:
            self._fault_at[at_sync] = -2

    def _go_fault(self, code: int) -> None:
        self.state, self.error_code, self.torque = "fault reaction active", code, 0
        self.node.emcy.send(code, self._register(), b"\x00\x00\x00\x00\x00")

    # ---- PDOs
    def _layout(self, comm: int) -> tuple[int, int, list] | None:
        cob = self.raw(comm, 1)
        if cob & VALID:
            return None
        mapping = comm + 0x200
        entries = []
        for k in range(1, self.raw(mapping, 0) + 1):
            v = self.raw(mapping, k)
            entries.append((v >> 16, v >> 8 & 0xFF, self.node._find_object(v >> 16, v >> 8 & 0xFF)))
        return cob & 0x7FF, self.raw(comm, 2), entries

    def _start_pdos(self) -> None:
        self._stop_pdos()
        self._dirty = False
        od = self.node.object_dictionary
        for n in range(4):
            lay = self._layout(0x1400 + n) if 0x1400 + n in od else None
            if lay is not None and lay[2]:
                self._rpdos[lay[0]] = lay
                self.network.subscribe(lay[0], self._on_rpdo)
            lay = self._layout(0x1800 + n) if 0x1800 + n in od else None
            if lay is not None and lay[2]:
                if lay[1] <= 240:
                    self._tpdos.append(lay)
                else:
                    timer = self.raw(0x1800 + n, 5)
                    if timer:
                        self._timers.append((lay, self.network.send_periodic(lay[0], self._pack(lay[2]),
                                                                             timer / 1000)))
        self._sync_cob = self.raw(0x1005) & 0x7FF
        self.network.subscribe(self._sync_cob, self._on_sync)

    def _stop_pdos(self) -> None:
        for cob in self._rpdos:
            self.network.unsubscribe(cob, self._on_rpdo)
        if self._sync_cob is not None:
            self.network.unsubscribe(self._sync_cob, self._on_sync)
            self._sync_cob = None
        for _, task in self._timers:
            task.stop()
        self._rpdos, self._tpdos, self._timers, self._pending = {}, [], [], {}

    def _pack(self, entries) -> bytes:
        return b"".join(self.node.get_data(i, s) for i, s, _ in entries)

    def _on_rpdo(self, can_id, data, ts) -> None:
        with self.lock:
            lay = self._rpdos.get(can_id)
            if lay is None:
                return
            if len(data) < sum(len(od) for _, _, od in lay[2]) // 8:
                self.node.emcy.send(0x8210, 0x11)           # PDO not processed due to length error
                return
            values, off = {}, 0
            for index, _, od in lay[2]:
                values[index] = od.decode_raw(bytes(data[off:off + len(od) // 8]))
                off += len(od) // 8
            self.received.append((self.syncs, self.state, self.nmt, can_id, values))
            if self.nmt != "OPERATIONAL":
                return
            if lay[1] <= 240:
                self._pending[can_id] = bytes(data)
            else:
                self._apply(lay, bytes(data))

    def _apply(self, lay, data: bytes) -> None:
        state, off, cw, target = self.state, 0, None, None
        for index, sub, od in lay[2]:
            n = len(od) // 8
            value = od.decode_raw(data[off:off + n])
            off += n
            if index == 0x6040:
                cw = value
            elif index == 0x6071:
                target = value
                self._target = value
            self.node.data_store.setdefault(index, {})[sub] = data[off - n:off]
        self.applied.append((self.syncs, state, cw if cw is not None else self._cw,
                             target if target is not None else self._target))
        if cw is not None:
            self._controlword(cw)

    def _on_sync(self, can_id, data, ts) -> None:
        with self.lock:
            if self._dirty:
                self._start_pdos()
            self.syncs += 1
            for cob in sorted(self._pending):
                self._apply(self._rpdos[cob], self._pending[cob])
            self._pending = {}
            code = self._fault_at.pop(self.syncs, None)
            if code == -1:
                self.state = "switch on disabled"
            elif code == -2:
                self.state = "quick stop active"
            elif code is not None:
                self._go_fault(code)
            elif self.state == "fault reaction active":
                self.state = "fault"                        # transition 14: the reaction has ended
            elif self.state == "quick stop active" and not 5 <= self.raw(0x605A) <= 8:
                self.state = "switch on disabled"           # transition 12: the quick stop has ended
            on = self.state == "operation enabled" and self._mode() in TORQUE_MODES
            self.torque = self._target if on else 0
            self.velocity += self.torque
            self.position += self.velocity // 100
            for cob, tt, entries in self._tpdos:
                if tt == 0 or self.syncs % tt == 0:
                    self.network.send_message(cob, self._pack(entries))
            for (cob, _, entries), task in self._timers:
                task.update(self._pack(entries))


class StandardDaq(StandardDrive):
    """A CiA 401 analogue input module (``standard_daq.eds``: 8 digital inputs 0x6000, 4 analogue
    inputs 0x6401, TPDO1/TPDO2 event-driven by default as CiA 401 predefines them). The CiA 301
    behaviour (NMT, SDO and PDO rules, heartbeat, EMCY) is the drive's; its CiA 402 part stays
    idle, since this dictionary has no 0x6040, 0x6060 or 0x6071. ``inputs`` (4 raw i16) is what
    0x6401:1-4 read."""

    eds = DAQ_EDS

    def __init__(self, network: canopen.Network, node_id: int):
        super().__init__(network, node_id)
        self.inputs = [0, 0, 0, 0]

    def _on_read(self, index, subindex, od):
        if index == 0x6401 and 1 <= subindex <= 4:
            return self.inputs[subindex - 1]
        if index == 0x6000:
            return 0 if subindex else None
        return super()._on_read(index, subindex, od)
