"""CANopen drive faults outside the cycle: an expedited SDO upload on a raw bus, and the CiA 402
fault reset. Used by :class:`drivers.canopen.CanopenDriver` after an error stop (0x603F) and by
the operator's fault reset (``POST /api/drivers/canopen/fault-reset``); never inside a cycle."""

from __future__ import annotations

import struct
import time
from typing import Any, Callable, Sequence

from drivers import canopen_bringup as cb
from drivers import canopen_map as cm
from drivers import emcy as em
from drivers.base import DriverError

#: CiA 402 states a fault reset acts on
FAULT_STATES = ("fault", "fault reaction active")


def sdo_upload(bus: Any, node_id: int, index: int, sub: int, timeout_s: float,
               other: Callable[[Any], Any] = lambda msg: None) -> bytes:
    """Expedited SDO upload (CiA 301 §7.2.4.3.3) on a python-can bus no ``canopen.Network`` serves:
    request on 0x600 + id, answer on 0x580 + id; every other frame that arrives meanwhile goes to
    ``other`` (the driver takes an EMCY as in a cycle). Returns the data bytes; raises DriverError
    on an abort, a segmented answer or no answer within ``timeout_s``."""
    import can

    bus.send(can.Message(arbitration_id=0x600 + node_id, is_extended_id=False,
                         data=bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0))))
    where = f"node {node_id}: SDO read 0x{index:04X}:{sub:02X}"
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None:
            break
        d = msg.data
        if msg.arbitration_id != 0x580 + node_id or len(d) < 8 or (d[1] | d[2] << 8, d[3]) != (index, sub):
            other(msg)
            continue
        if d[0] == 0x80:
            raise DriverError(f"{where} refused: abort {cb.abort_words(struct.unpack_from('<I', d, 4)[0])}")
        if d[0] & 0xE0 != 0x40 or not d[0] & 0x02:
            raise DriverError(f"{where}: not an expedited answer (command 0x{d[0]:02X})")
        return bytes(d[4:8 - ((d[0] >> 2) & 3 if d[0] & 1 else 0)])
    raise DriverError(f"{where}: no answer within {timeout_s:g} s")


def reset_faults(bus: Any, amplifiers: Sequence[cm.NodeMap], sdo_timeout_s: float,
                 timeout_s: float = 2.0) -> list[dict[str, Any]]:
    """CiA 402 fault reset (§6.3: a rising edge of controlword bit 7) of ``amplifiers`` on ``bus``.

    Per amplifier: read the statusword and the error code 0x603F; one in fault gets controlword
    0x00 → 0x80 → 0x00 by SDO and must leave the fault state within ``timeout_s``. Nothing else is
    sent (no NMT, no enable): the drive stays disabled until the next start. Returns per amplifier
    ``{"node", "node_id", "was", "fault_code", "fault_hex", "fault", "now", "cleared", "emcy"}``
    (``emcy``: the EMCYs it sent meanwhile, decoded). Raises DriverError when one does not answer."""
    import canopen

    net = canopen.Network(bus)
    net.NOTIFIER_CYCLE = 0.02
    seen: dict[int, list[dict[str, Any]]] = {nd.node_id: [] for nd in amplifiers}
    out = []
    try:
        net.connect()
        for nd in amplifiers:
            net.subscribe(em.EMCY_BASE + nd.node_id,
                          lambda cob, data, ts: seen[cob - em.EMCY_BASE].append(em.decode(data).as_dict()))
        for nd in amplifiers:
            rn = canopen.RemoteNode(nd.node_id, canopen.ObjectDictionary())
            net.add_node(rn)
            rn.sdo.RESPONSE_TIMEOUT = sdo_timeout_s

            def sdo(op: str, index: int, value: int = 0) -> int:
                try:
                    if op == "w":
                        rn.sdo.download(index, 0, struct.pack("<H", value))
                        return value
                    return struct.unpack_from("<H", rn.sdo.upload(index, 0).ljust(2, b"\0"))[0]
                except Exception as exc:
                    raise DriverError(f"canopen: amplifier {nd.name!r} (id {nd.node_id}): SDO "
                                      f"{'write' if op == 'w' else 'read'} 0x{index:04X} failed ({exc}); "
                                      "check wiring, bitrate and node id") from exc

            was = cm.statusword_state(sdo("r", 0x6041))
            code = sdo("r", 0x603F)
            now = was
            if was in FAULT_STATES:
                for cw in (0x00, cm.CW_FAULT_RESET, 0x00):   # bit 7 low, its rising edge, low again
                    sdo("w", 0x6040, cw)
                deadline = time.monotonic() + timeout_s
                while (now := cm.statusword_state(sdo("r", 0x6041))) in FAULT_STATES and time.monotonic() < deadline:
                    time.sleep(0.005)   # the drive's own reaction time: a poll of its statusword
            out.append({"node": nd.name, "node_id": nd.node_id, "was": was, "fault_code": code,
                        "fault_hex": f"0x{code:04X}", "fault": em.describe(code), "now": now,
                        "cleared": now not in FAULT_STATES})
        time.sleep(0.02)   # a real drive may send its error-reset EMCY just after the state change
        for r in out:
            r["emcy"] = seen[r["node_id"]]
    finally:
        if net.notifier is not None:
            net.notifier.stop(1.0)
    return out
