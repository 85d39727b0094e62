"""Device emulator: plays the amplifier(s) and the DAQ of a CANopen mapping on a
python-can bus, running the simulated plant (``armlab emulate-can``).

Each device of the mapping (:mod:`drivers.canopen_map`) becomes a
``canopen.LocalNode`` with an object dictionary holding its profile objects
and its PDO parameters, so the driver configures it exactly as it would a
real device: NMT, SDO writes of the mode of operation, the PDO
communication/mapping parameters (0x1400/0x1600, 0x1800/0x1A00, CiA 301
§7.4.8), the CiA 402 state machine driven by the controlword. The PDO layouts
the emulator transmits are rebuilt from its own mapping parameters when the
node is started, so a mapping the driver writes wrongly shows up as wrong data.

Timing, CiA 402 cyclic synchronous torque: the target torque of an RPDO is
latched and takes effect at the next SYNC. On SYNC k the emulator advances the
plant by one period with the torque latched since SYNC k−1, samples the
sensors (the spec's noise models) and sends every TPDO. That is exactly the
``sim`` driver's read → write timing, one period per SYNC.

Fault injection for rehearsals and tests: :meth:`CanEmulator.silence` (the
devices stop answering, e.g. a cable pulled) and :meth:`CanEmulator.inject_fault`
(an amplifier goes to the CiA 402 *fault* state).

Threads: everything runs in the emulator's ``can.Notifier`` thread; on the
in-process ``virtual`` interface it therefore runs beside the loop, in its
process.
"""

from __future__ import annotations

import collections
import logging
import struct
import threading
from typing import Any

import numpy as np

from drivers import canopen_map as cm
from drivers.sim import warm_stepper
from plant.rig import Rig

log = logging.getLogger(__name__)

_DEVICE_TYPE = {"cia402": 0x00020192, "cia401": 0x000F0191}
_COMM_BASE = {"rpdo": 0x1400, "tpdo": 0x1800}
_MAP_BASE = {"rpdo": 0x1600, "tpdo": 0x1A00}


def _od(node: cm.NodeMap):
    """Object dictionary of one emulated device (profile objects + PDO parameters)."""
    from canopen import objectdictionary as od

    d = od.ObjectDictionary()
    codes = cm.OD_TYPE_CODES

    def var(name, index, sub, typ, default=0, access="rw"):
        v = od.ODVariable(name, index, sub)
        v.data_type, v.access_type, v.default = codes[typ], access, default
        return v

    def add_var(index, typ, default=0, name=None):
        if index not in d:
            d.add_object(var(name or f"0x{index:04X}", index, 0, typ, default))

    def add_sub(index, sub, typ, default=0, name=None):
        if index not in d:
            rec = od.ODRecord(name or f"0x{index:04X}", index)
            rec.add_member(var("count", index, 0, "u8", 0))
            d.add_object(rec)
        rec = d[index]
        if sub and sub not in rec:
            rec.add_member(var(f"sub{sub}", index, sub, typ, default))
            rec[0].default = max(rec[0].default or 0, sub)

    add_var(0x1000, "u32", _DEVICE_TYPE[node.profile], "device type")
    add_var(0x1017, "u16", 0, "producer heartbeat time")
    if node.profile == "cia402":
        for index, typ, default in ((0x6040, "u16", 0), (0x6041, "u16", cm.STATUSWORD["switch on disabled"]),
                                    (0x6060, "i8", 0), (0x6061, "i8", 0), (0x6064, "i32", 0), (0x606C, "i32", 0),
                                    (0x6071, "i16", 0), (0x6076, "u32", 1000), (0x6077, "i16", 0)):
            add_var(index, typ, default)
    for kind, pdos in (("rpdo", node.rpdos), ("tpdo", node.tpdos)):
        for pdo in pdos:
            n = pdo.number - 1
            add_sub(_COMM_BASE[kind] + n, 1, "u32", pdo.cob_id, "communication parameter")
            add_sub(_COMM_BASE[kind] + n, 2, "u8", 1)  # transmission type 1: every SYNC
            for k, mv in enumerate(pdo.mapping_values(), start=1):
                add_sub(_MAP_BASE[kind] + n, k, "u32", mv, "mapping parameter")
            for k in range(len(pdo.entries) + 1, 9):
                add_sub(_MAP_BASE[kind] + n, k, "u32", 0)
            d[_MAP_BASE[kind] + n][0].default = len(pdo.entries)
            for e in pdo.entries:
                if e.subindex == 0:
                    add_var(e.index, e.type)
                else:
                    add_sub(e.index, e.subindex, e.type)
    for w in node.sdo:
        if w.subindex == 0:
            add_var(w.index, w.type)
        else:
            add_sub(w.index, w.subindex, w.type)
    return d


class _Device:
    """One emulated node: its LocalNode, CiA 402 state and current PDO layouts."""

    def __init__(self, emu: "CanEmulator", node: cm.NodeMap):
        import canopen

        self.emu, self.map = emu, node
        self.local = canopen.LocalNode(node.node_id, _od(node))
        self.state = "switch on disabled" if node.profile == "cia402" else "n/a"
        self.operational = False
        self.fault = False
        # object (index, sub) → entry of the mapping file: the device's wiring and units
        self.objects = {(e.index, e.subindex): e for p in node.rpdos + node.tpdos for e in p.entries}
        self.rpdos: dict[int, tuple[cm.Pdo, list[str]]] = {}
        self.tpdos: list[tuple[cm.Pdo, bytearray]] = []
        self.local.add_write_callback(self._on_sdo_write)
        self.local.add_read_callback(self._on_sdo_read)

    def raw(self, index: int, sub: int = 0) -> int:
        obj = self.local._find_object(index, sub)
        data = self.local.data_store.get(index, {}).get(sub)
        if data is None:
            return int(obj.default or 0)
        return int(obj.decode_raw(data))

    # ---- CiA 402 state machine (controlword → state), §6.3
    def controlword(self, cw: int) -> None:
        s = self.state
        if self.fault:
            if cw & cm.CW_FAULT_RESET:
                self.fault = False
                self.state = "switch on disabled"
            return
        if cw & 0x02 == 0:                       # disable voltage
            self.state = "switch on disabled"
        elif cw & 0x04 == 0:                     # quick stop
            self.state = "switch on disabled" if s in ("ready to switch on", "switched on") else "quick stop active"
        elif cw & 0x0F == cm.CW_SHUTDOWN:
            self.state = "ready to switch on"
        elif cw & 0x0F == cm.CW_SWITCH_ON:
            if s in ("ready to switch on", "operation enabled"):
                self.state = "switched on"
        elif cw & 0x0F == cm.CW_ENABLE_OPERATION:
            if s in ("switched on", "quick stop active", "ready to switch on"):
                self.state = "operation enabled" if s != "ready to switch on" else "switched on"

    @property
    def statusword(self) -> int:
        return cm.STATUSWORD["fault" if self.fault else self.state] if self.map.profile == "cia402" else 0

    @property
    def enabled(self) -> bool:
        """Torque is produced only when enabled and in cyclic synchronous torque mode."""
        return (self.map.profile == "cia402" and not self.fault and self.state == "operation enabled"
                and self.raw(0x6060) == cm.MODE_CYCLIC_SYNC_TORQUE)

    def _on_sdo_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            self.controlword(struct.unpack_from("<H", data)[0])

    def _on_sdo_read(self, index: int, subindex: int, od: Any):
        if index == 0x6041:
            return self.statusword
        if index == 0x6061:
            return self.raw(0x6060)
        return None

    # ---- PDO layouts from the device's own mapping parameters
    def rebuild_pdos(self) -> None:
        self.rpdos, self.tpdos = {}, []
        for kind, pdos in (("rpdo", self.map.rpdos), ("tpdo", self.map.tpdos)):
            for p in pdos:
                n = p.number - 1
                cob = self.raw(_COMM_BASE[kind] + n, 1)
                if cob & 0x80000000:      # PDO disabled
                    continue
                entries = []
                for k in range(1, self.raw(_MAP_BASE[kind] + n, 0) + 1):
                    index, sub, bits = cm.parse_mapping_value(self.raw(_MAP_BASE[kind] + n, k))
                    e = self.objects.get((index, sub))
                    if e is None or e.bits != bits:
                        log.warning("node %d: %s %d maps unknown object 0x%04X:%02X (%d bits); ignored",
                                    self.map.node_id, kind, p.number, index, sub, bits)
                        continue
                    entries.append(e)
                if entries:
                    pdo = cm.Pdo(cob & 0x7FF, entries, p.number)
                    if kind == "rpdo":
                        self.rpdos[pdo.cob_id] = (pdo, [e.signal for e in entries])
                    else:
                        self.tpdos.append((pdo, bytearray(8)))


class CanEmulator:
    """The devices of a mapping on a python-can bus, driven by the simulated plant.

    Parameters
    ----------
    rig : the rig the devices belong to (the plant is ``plant.simulate.Stepper``)
    bus_config : python-can keyword arguments (``interface``, ``channel``, ``bitrate`` …)
    map_file : mapping file (None: the built-in ``drivers/canopen_map.toml``)
    effects, seed, noise : as the ``sim`` driver's options
    silence_after : stop answering after this many SYNCs (fault injection), or None
    """

    def __init__(self, rig: Rig, bus_config: dict[str, Any], *, map_file: str | None = None,
                 effects: list[str] | tuple[str, ...] = (), seed: int | None = None, noise: bool = True,
                 silence_after: int | None = None):
        from plant.simulate import Stepper

        self.rig, self.bus_config = rig, dict(bus_config)
        n_g = len(rig.gauges.positions) if rig.kind == "flexible_arm" else 3
        self.map = cm.load_map(map_file, rig.kind, n_g)
        self.stepper = Stepper(rig, effects, rng=np.random.default_rng(seed), noise=noise)
        warm_stepper(rig, effects, noise)   # compile/load the kernels now, not on the first SYNC
        self.inputs, self.outputs = cm.required_signals(rig.kind, n_g)
        self.u = np.zeros(len(self.inputs))
        self.syncs = 0
        self.silence_after = silence_after
        self.silent = False
        #: (sync count, signal, value) of every command received, newest last
        self.commands: collections.deque = collections.deque(maxlen=20000)
        self._lock = threading.Lock()
        self._network = None
        self._devices: list[_Device] = []
        self._latched = {s: 0.0 for s in self.inputs}
        self._owner = {}   # input signal → device that actuates it

    # ---- lifecycle
    def start(self) -> "CanEmulator":
        import can
        import canopen

        bus = can.Bus(**self.bus_config)
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = 0.05
        self._devices = [_Device(self, n) for n in self.map.nodes]
        for dev in self._devices:
            net.add_node(dev.local)
            for p in dev.map.rpdos:
                for e in p.entries:
                    if e.signal in self._latched:
                        self._owner[e.signal] = dev
        net.subscribe(0, self._on_nmt)
        net.subscribe(self.map.sync_cob_id, self._on_sync)
        for dev in self._devices:
            for p in dev.map.rpdos:
                net.subscribe(p.cob_id, self._on_rpdo)
        self._network = net
        net.connect()
        for dev in self._devices:   # boot-up: INITIALISING → PRE-OPERATIONAL
            dev.local.nmt.state = "PRE-OPERATIONAL"
            net.send_message(0x700 + dev.map.node_id, [0])
        return self

    def stop(self) -> None:
        net, self._network = self._network, None
        if net is not None:
            net.disconnect()

    def __enter__(self) -> "CanEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- fault injection
    def silence(self, on: bool = True) -> None:
        """Stop (or resume) transmitting: the devices go quiet but still listen."""
        self.silent = on

    def inject_fault(self, node: str) -> None:
        """Put an amplifier into the CiA 402 fault state (cleared by a fault-reset controlword)."""
        next(d for d in self._devices if d.map.name == node).fault = True

    def device_state(self, node: str) -> str:
        d = next(d for d in self._devices if d.map.name == node)
        return "fault" if d.fault else d.state

    # ---- bus handlers (notifier thread)
    def _on_nmt(self, can_id: int, data: bytearray, ts: float) -> None:
        cmd, nid = data[0], data[1]
        for dev in self._devices:
            if nid not in (0, dev.map.node_id):
                continue
            if cmd == cm.NMT_START:
                dev.rebuild_pdos()
                dev.operational = True
            elif cmd in (cm.NMT_STOP, cm.NMT_PRE_OPERATIONAL):
                dev.operational = False
            elif cmd in (cm.NMT_RESET_NODE, cm.NMT_RESET_COMMUNICATION):
                dev.operational = False
                if cmd == cm.NMT_RESET_NODE:
                    dev.state = "switch on disabled" if dev.map.profile == "cia402" else "n/a"
                self._network.send_message(0x700 + dev.map.node_id, [0])

    def _on_rpdo(self, can_id: int, data: bytearray, ts: float) -> None:
        for dev in self._devices:
            hit = dev.rpdos.get(can_id)
            if hit is None or not dev.operational:
                continue
            pdo, signals = hit
            raws = pdo.decode_raw(data)
            for e, sig, raw in zip(pdo.entries, signals, raws):
                if sig == "controlword":
                    dev.controlword(raw)
                elif sig in self._latched:
                    v = e.from_raw(raw)
                    self._latched[sig] = v
                    self.commands.append((self.syncs, sig, v))

    def _on_sync(self, can_id: int, data: bytearray, ts: float) -> None:
        st = self.stepper
        if self.syncs > 0:
            for j, sig in enumerate(self.inputs):
                dev = self._owner.get(sig)
                self.u[j] = self._latched[sig] if dev is not None and dev.enabled else 0.0
            st.apply(float(self.u[0]) if self.rig.kind == "flexible_arm" else self.u)
        self.syncs += 1
        if self.silence_after is not None and self.syncs > self.silence_after:
            self.silent = True
        y = st.measure()
        if self.silent:
            return
        values = dict(zip(self.outputs, y.tolist()))
        if self.rig.kind == "flexible_arm":
            values["motor_velocity"] = values["theta_dot"]
        net = self._network
        if net is None:   # stopping
            return
        for dev in self._devices:
            if not dev.operational:
                continue
            values["statusword"] = dev.statusword
            for pdo, buf in dev.tpdos:
                pdo.encode([values.get(e.signal, 0.0) for e in pdo.entries], buf)
                net.send_message(pdo.cob_id, buf[:pdo.size])
