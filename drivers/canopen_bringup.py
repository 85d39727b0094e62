"""CANopen bring-up by the standard: what :class:`drivers.canopen.CanopenDriver` does at open,
before the cycle starts, through the ``canopen`` package (SDO client, NMT).

The order follows the CiA 302-2 boot-up of a slave, then CiA 402 device control:

1. NMT *reset communication* to each node and wait for its boot-up message (0x700 + id, one
   byte 0x00): the node is then pre-operational, its communication objects at their stored
   values (:func:`boot`);
2. per node, 0x1000 device type: its profile (low 16 bits) must be 402 for an amplifier, 401
   for a DAQ; 0x1018 identity (vendor ID, product code, revision, serial) is read and compared
   with the mapping's ``vendor_id``/``product_code`` when given (:func:`identify`);
3. per amplifier: the statusword (a drive in *fault* refuses the start with its 0x603F), 0x6502
   supported drive modes, where the drive has it, must hold the mode's bit (mode m is bit m − 1: profile torque 4 bit 3,
   cyclic synchronous torque 10 bit 9), 0x6060 is written and 0x6061 must show it
   (:func:`set_mode`);
4. the node's ``sdo`` list, the SYNC counter 0x1019, the SYNC COB-ID 0x1005 (the mapping's, as a
   consumer), and with ``configure_pdos`` every mapped PDO (CiA 301 §7.4.8: disable under its
   old COB-ID, set the new one, clear, map, count, enable) while every other PDO the node has is
   disabled (bit 31 of its COB-ID): a drive's factory TPDOs would otherwise load the bus
   (:func:`configure_pdos`);
5. the heartbeat producer time 0x1017 (the driver consumes it, :mod:`drivers.canopen`);
6. NMT *start*, then per amplifier controlword 0x06 → 0x07 → 0x0F, the statusword checked
   after each (:func:`enable`).

Every error names the node, the object, the value and the rule; an SDO abort is given in the
words of CiA 301 table 22 (:data:`SDO_ABORTS`).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from typing import Any

from drivers import canopen_map as cm
from drivers import emcy as em
from drivers.base import DriverError

log = logging.getLogger(__name__)

#: SDO abort codes, CiA 301 §7.2.4.3.17 table 22
SDO_ABORTS: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x05040002: "invalid block size (block mode only)",
    0x05040003: "invalid sequence number (block mode only)",
    0x05040004: "CRC error (block mode only)",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write only object",
    0x06010002: "attempt to write a read only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed the PDO length",
    0x06040043: "general parameter incompatibility",
    0x06040047: "general internal incompatibility in the device",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter (download only)",
    0x06090031: "value of parameter written too high (download only)",
    0x06090032: "value of parameter written too low (download only)",
    0x06090036: "maximum value is less than minimum value",
    0x060A0023: "resource not available: SDO connection",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred or stored to the application because of local control",
    0x08000022: "data cannot be transferred or stored to the application because of the present device state",
    0x08000023: "object dictionary dynamic generation fails or no object dictionary is present",
    0x08000024: "no data available",
}

#: CiA 301 profile numbers (0x1000 bits 0-15) of the mapping's profiles
PROFILE_NUMBER = {"cia402": 402, "cia401": 401}
#: the modes of operation the driver can command torque in (0x6060)
TORQUE_MODES = {4: "profile torque", 10: "cyclic synchronous torque"}
#: NMT states in a heartbeat (CiA 301 §7.2.8.3.2)
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
#: PDOs probed for disabling when unused: the pre-defined connection set has 4 of each; a node
#: answering "does not exist" ends the probe earlier
MAX_PDOS = 8


def abort_words(code: int) -> str:
    """``0x06090030 invalid value for parameter (download only)``; an unknown code says so."""
    return f"0x{code:08X} {SDO_ABORTS.get(code, 'not an abort code of CiA 301')}"


def who(nd: cm.NodeMap) -> str:
    return f"{'amplifier' if nd.profile == 'cia402' else 'device'} {nd.name!r} (id {nd.node_id})"


class Sdo:
    """A node's SDO client (``canopen.RemoteNode.sdo``) with errors in words."""

    def __init__(self, nd: cm.NodeMap, remote: Any):
        self.nd, self.remote = nd, remote

    def _error(self, what: str, exc: Exception) -> DriverError:
        code = getattr(exc, "code", None)
        if code is not None:
            return DriverError(f"canopen: {who(self.nd)}: SDO {what} refused: abort {abort_words(code)}")
        return DriverError(f"canopen: {who(self.nd)}: SDO {what} failed ({exc}); check wiring, bit rate and "
                           "node id")

    @staticmethod
    def _unpack(data: bytes, typ: str) -> int:
        code, bits = cm.TYPES[typ][:2]
        return struct.unpack_from("<" + code, bytes(data).ljust(bits // 8, b"\0"))[0]

    def read(self, index: int, sub: int, typ: str) -> int:
        try:
            data = self.remote.sdo.upload(index, sub)
        except Exception as exc:
            raise self._error(f"read 0x{index:04X}:{sub:02X}", exc) from exc
        return self._unpack(data, typ)

    def write(self, index: int, sub: int, typ: str, value: int) -> None:
        try:
            self.remote.sdo.download(index, sub, struct.pack("<" + cm.TYPES[typ][0], value))
        except Exception as exc:
            raise self._error(f"write 0x{index:04X}:{sub:02X} = 0x{value & 0xFFFFFFFF:X}", exc) from exc

    def exists(self, index: int, sub: int, typ: str) -> int | None:
        """The value, or None when the node answers that the object (or sub-index) does not exist."""
        try:
            data = self.remote.sdo.upload(index, sub)
        except Exception as exc:
            if getattr(exc, "code", None) in (0x06020000, 0x06090011):
                return None
            raise self._error(f"read 0x{index:04X}:{sub:02X}", exc) from exc
        return self._unpack(data, typ)


def boot(net: Any, nodes: list[cm.NodeMap], timeout_s: float) -> None:
    """NMT reset communication to each node; every one must send its boot-up within ``timeout_s``."""
    booted = {nd.node_id: threading.Event() for nd in nodes}

    def on_boot(can_id: int, data: bytearray, ts: float) -> None:
        if len(data) >= 1 and data[0] == 0x00:
            booted[can_id - 0x700].set()

    for nid in booted:
        net.subscribe(0x700 + nid, on_boot)
    try:
        for nd in nodes:
            net.send_message(0, cm.nmt_frame(cm.NMT_RESET_COMMUNICATION, nd.node_id))
        deadline = time.monotonic() + timeout_s
        for ev in booted.values():
            ev.wait(max(0.0, deadline - time.monotonic()))
    finally:
        for nid in booted:
            net.unsubscribe(0x700 + nid, on_boot)
    silent = [nd for nd in nodes if not booted[nd.node_id].is_set()]
    if silent:
        raise DriverError(f"canopen: no boot-up message (0x700 + node id, data 0x00) within {timeout_s:g} s of NMT "
                          f"reset communication from {', '.join(who(nd) for nd in silent)}: check wiring, bit rate, "
                          "node id and the device's power")


def identify(sdo: Sdo, nd: cm.NodeMap) -> dict[str, Any]:
    """Check 0x1000 (profile) and read 0x1018 (identity); compare with the mapping's expectations."""
    dt = sdo.read(0x1000, 0, "u32")
    want = PROFILE_NUMBER[nd.profile]
    if dt & 0xFFFF != want:
        raise DriverError(f"canopen: {who(nd)}: 0x1000 device type = 0x{dt:08X} is profile {dt & 0xFFFF} (CiA "
                          f"{dt & 0xFFFF}); the mapping's {nd.profile} needs profile {want} (0x{want:04X} in bits 0-15)"
                          ": check the node id")
    n = sdo.exists(0x1018, 0, "u8") or 1
    ident: dict[str, Any] = {"device_type": dt}
    for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
        if sub <= n:
            v = sdo.exists(0x1018, sub, "u32")
            if v is not None:
                ident[key] = v
    for key, sub in (("vendor_id", 1), ("product_code", 2)):
        expected = getattr(nd, key)
        if expected is not None and ident.get(key) != expected:
            got = ident.get(key)
            raise DriverError(f"canopen: {who(nd)}: 0x1018:{sub:02X} {key.replace('_', ' ')} = "
                              f"{'absent' if got is None else f'0x{got:08X}'}; the mapping expects 0x{expected:08X}: "
                              "another device answers at this node id")
    return ident


def mode_of(nd: cm.NodeMap) -> int:
    """The mode of operation the node is run in: its ``sdo`` list's 0x6060, else cyclic synchronous torque."""
    mode = next((w.value for w in nd.sdo if w.index == 0x6060), cm.MODE_CYCLIC_SYNC_TORQUE)
    if mode not in TORQUE_MODES:
        modes = ", ".join(f"{m} ({w})" for m, w in TORQUE_MODES.items())
        raise DriverError(f"canopen: {who(nd)}: 0x6060 = {mode} in the mapping's sdo list: the driver commands "
                          f"torque, so the mode must be one of {modes}")
    return mode


def refuse_fault(sdo: Sdo, nd: cm.NodeMap) -> None:
    """A start on a drive in fault is refused with its error code (before any controlword)."""
    if cm.statusword_state(sdo.read(0x6041, 0, "u16")) in ("fault", "fault reaction active"):
        code = sdo.read(0x603F, 0, "u16")
        raise DriverError(f"canopen: {who(nd)} is in the CiA 402 fault state: error code 0x603F = 0x{code:04X} "
                          f"({em.describe(code)}). Remove the cause, then reset the fault (POST "
                          "/api/drivers/canopen/fault-reset, or the dashboard's 'Fault reset' button) and start again")


def set_mode(sdo: Sdo, nd: cm.NodeMap, timeout_s: float) -> int:
    """Check 0x6502 for the mode, write 0x6060, wait until 0x6061 shows it."""
    mode = mode_of(nd)
    supported = sdo.exists(0x6502, 0, "u32")
    bit = mode - 1
    if supported is None:    # older drives lack it: 0x6061 below is then the only check
        log.warning("canopen: %s has no 0x6502 supported drive modes; the mode is checked by 0x6061 alone", who(nd))
    elif not supported >> bit & 1:
        has = [w for m, w in TORQUE_MODES.items() if supported >> (m - 1) & 1]
        raise DriverError(f"canopen: {who(nd)}: 0x6502 supported drive modes = 0x{supported:08X} lacks "
                          f"{TORQUE_MODES[mode]} (bit {bit})"
                          + (f"; it has {', '.join(has)}: set 0x6060 in the node's sdo list accordingly" if has else
                             "; it has no torque mode the driver can use"))
    sdo.write(0x6060, 0, "i8", mode)
    deadline = time.monotonic() + timeout_s
    while (shown := sdo.read(0x6061, 0, "i8")) != mode:
        if time.monotonic() > deadline:
            raise DriverError(f"canopen: {who(nd)}: 0x6061 modes of operation display = {shown} {timeout_s:g} s after "
                              f"0x6060 = {mode} ({TORQUE_MODES[mode]}): the drive did not change mode")
        time.sleep(0.002)
    return mode


def configure_pdos(sdo: Sdo, nd: cm.NodeMap) -> list[str]:
    """Write the mapped PDOs (CiA 301 §7.4.8) and disable the node's others; returns the disabled ones."""
    disabled = []
    for comm, mapping, pdos, kind in ((0x1400, 0x1600, nd.rpdos, "RPDO"), (0x1800, 0x1A00, nd.tpdos, "TPDO")):
        used = {p.number for p in pdos}
        for n in range(1, MAX_PDOS + 1):
            if n in used:
                continue
            cob = sdo.exists(comm + n - 1, 1, "u32")
            if cob is None:
                if n > max(used | {4}):
                    break
                continue
            if not cob & 0x80000000:
                sdo.write(comm + n - 1, 1, "u32", cob | 0x80000000)
                disabled.append(f"{kind}{n} 0x{cob & 0x7FF:03X}")
        for p in pdos:
            k = p.number - 1
            cur = sdo.read(comm + k, 1, "u32")
            if not cur & 0x80000000:     # CiA 301: bits 0-29 may not change while the PDO is valid
                sdo.write(comm + k, 1, "u32", cur | 0x80000000)
            if cur & 0x7FF != p.cob_id:
                sdo.write(comm + k, 1, "u32", 0x80000000 | p.cob_id)
            sdo.write(comm + k, 2, "u8", 1)
            sdo.write(mapping + k, 0, "u8", 0)
            for j, mv in enumerate(p.mapping_values(), start=1):
                sdo.write(mapping + k, j, "u32", mv)
            sdo.write(mapping + k, 0, "u8", len(p.entries))
            sdo.write(comm + k, 1, "u32", p.cob_id)
    return disabled


def sync_consumer(sdo: Sdo, nd: cm.NodeMap, cob_id: int) -> None:
    """0x1005 COB-ID SYNC (CiA 301 §7.5.2.6): the node must consume the mapping's SYNC COB-ID and
    not generate SYNCs itself (bit 30); a node without 0x1005 is left alone."""
    v = sdo.exists(0x1005, 0, "u32")
    if v is not None and (v & 0x7FF != cob_id or v & 0x40000000):
        sdo.write(0x1005, 0, "u32", cob_id)


def enable(sdo: Sdo, nd: cm.NodeMap, timeout_s: float) -> None:
    """CiA 402 shutdown → switch on → enable operation, each state confirmed by the statusword."""
    for cw, want in ((cm.CW_SHUTDOWN, "ready to switch on"), (cm.CW_SWITCH_ON, "switched on"),
                     (cm.CW_ENABLE_OPERATION, "operation enabled")):
        sdo.write(0x6040, 0, "u16", cw)
        deadline = time.monotonic() + timeout_s
        while (got := cm.statusword_state(sw := sdo.read(0x6041, 0, "u16"))) != want:
            if time.monotonic() > deadline:
                local = "" if sw & 0x0200 else (": statusword bit 9 (remote) is 0, the drive ignores the controlword "
                                                 "while under local control; switch it to fieldbus control")
                raise DriverError(f"canopen: {who(nd)} is {got!r} (0x6041 statusword = 0x{sw:04X}) after controlword "
                                  f"0x{cw:04X}; expected {want!r}{local}")
            time.sleep(0.002)


def bring_up(net: Any, m: cm.CanMap, *, sdo_timeout_s: float, boot_timeout_s: float,
             heartbeat_ms: int) -> dict[str, dict[str, Any]]:
    """Steps 1-6 of the module docstring on a connected ``canopen.Network``; returns per node
    name its identity (0x1000, 0x1018), the mode (amplifiers) and the PDOs it disabled."""
    import canopen

    sdos = {}
    for nd in m.nodes:
        rn = canopen.RemoteNode(nd.node_id, canopen.ObjectDictionary())
        net.add_node(rn)
        rn.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        sdos[nd.name] = Sdo(nd, rn)
    boot(net, list(m.nodes), boot_timeout_s)
    out = {}
    for nd in m.nodes:
        sdo = sdos[nd.name]
        info = identify(sdo, nd)
        if nd.profile == "cia402":
            refuse_fault(sdo, nd)
            info["mode"] = set_mode(sdo, nd, sdo_timeout_s)
        for w in nd.sdo:
            if w.index != 0x6060:
                sdo.write(w.index, w.subindex, w.type, w.value)
        # CiA 301 0x1019: every consumer expects SYNCs of 1 byte, counting 1..N (the sdo list's value wins)
        if m.sync_counter and not any(w.index == 0x1019 for w in nd.sdo):
            try:
                sdo.write(0x1019, 0, "u8", m.sync_counter)
            except DriverError as exc:
                raise DriverError(f"{exc}. A device without the SYNC counter object 0x1019: set [sync] counter = 0 "
                                  "in the mapping file") from exc
        sync_consumer(sdo, nd, m.sync_cob_id)
        info["disabled_pdos"] = configure_pdos(sdo, nd) if m.configure_pdos else []
        if heartbeat_ms:
            sdo.write(0x1017, 0, "u16", heartbeat_ms)
        out[nd.name] = info
    net.send_message(0, cm.nmt_frame(cm.NMT_START))
    for nd in m.nodes:
        if nd.profile == "cia402":
            enable(sdos[nd.name], nd, sdo_timeout_s)
    return out
