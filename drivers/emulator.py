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
(an amplifier goes to the CiA 402 *fault* state with an error code in 0x603F
and sends its EMCY; a rising edge of controlword bit 7 clears it and sends
the error-reset EMCY), also by option (``fault_after``, ``fault_code``).

Where it runs. :class:`EmulatorProcess` (what the ``canopen`` driver's
``emulator`` option starts) runs the devices in a child process of their own,
connected to the driver by a socket-pair bus (:mod:`drivers.canpair`): the
emulator's work on a SYNC (the plant step, the sensor models, the TPDOs) never
holds the loop process's GIL, and a stalled emulator can delay the data, never
the loop. In that process one thread does everything (:meth:`CanEmulator.serve`:
``select`` on the bus and the control socket, frames dispatched to the
``canopen`` local nodes as they come), so nothing inside the emulator competes
for its own GIL either. :meth:`CanEmulator.start` instead runs it on a
``can.Notifier`` thread on any python-can bus (``armlab emulate-can`` on a
SocketCAN or real adapter, or a test on the in-process ``virtual`` bus).
"""

from __future__ import annotations

import array
import collections
import json
import logging
import os
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers import canopen_map as cm
from drivers import emcy as em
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
    add_var(0x1001, "u8", 0, "error register")
    add_var(0x1019, "u8", 0, "synchronous counter overflow value")
    for sub, value in ((1, 0), (2, 0x0A4D), (3, 0x00010000), (4, node.node_id)):   # identity: vendor ID 0 (none)
        add_sub(0x1018, sub, "u32", value, "identity object")
    if node.profile == "cia402":
        for index, typ, default in ((0x603F, "u16", 0), (0x6040, "u16", 0),
                                    (0x6041, "u16", cm.STATUSWORD["switch on disabled"]),
                                    (0x6060, "i8", 0), (0x6061, "i8", 0), (0x6064, "i32", 0), (0x606C, "i32", 0),
                                    (0x6071, "i16", 0), (0x6076, "u32", 1000), (0x6077, "i16", 0),
                                    (0x6502, "u32", 0x208)):   # supported modes: profile, cyclic sync. torque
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
        self.error_code = 0          # 0x603F while in fault
        self._cw = 0                 # the last controlword (a fault reset is bit 7's rising edge)
        self.sync_dlc = 0            # the SYNC length 0x1019 implies (0, or 1 with a counter), set at NMT start
        self.sync_dlc_reported = False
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
        edge = cw & cm.CW_FAULT_RESET and not self._cw & cm.CW_FAULT_RESET
        self._cw = cw
        if self.fault:
            if edge:
                self.fault = False
                self.error_code = 0
                self.state = "switch on disabled"
                self.emcy(0)    # error reset / no error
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

    def go_fault(self, code: int) -> None:
        """The CiA 402 fault state with ``code`` in 0x603F, announced by an EMCY."""
        self.fault, self.error_code = True, code
        self.emcy(code)

    def emcy(self, code: int) -> None:
        net = self.emu._network
        if net is not None:
            net.send_message(em.EMCY_BASE + self.map.node_id, em.encode(code))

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
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return em.register_for(self.error_code)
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
    fault_after, fault_code : the first amplifier goes to the fault state with ``fault_code`` (and
        its EMCY) after this many SYNCs (0: at boot), or None
    """

    def __init__(self, rig: Rig, bus_config: dict[str, Any], *, map_file: str | None = None,
                 effects: list[str] | tuple[str, ...] = (), seed: int | None = None, noise: bool = True,
                 silence_after: int | None = None, reply_delay_ms: float = 0.0, fault_after: int | None = None,
                 fault_code: int = 0x2310):
        from plant.simulate import Stepper

        self.rig, self.bus_config = rig, dict(bus_config)
        n_g = len(rig.gauges.positions) if rig.kind == "flexible_arm" else 3
        self.map = cm.load_map(map_file, rig.kind, n_g)
        self.stepper = Stepper(rig, effects, rng=np.random.default_rng(seed), noise=noise)
        warm_stepper(rig, effects, noise)   # compile/load the kernels now, not on the first SYNC
        self.inputs, self.outputs = cm.required_signals(rig.kind, n_g)
        self.u = np.zeros(len(self.inputs))
        self.syncs = 0
        #: SYNC arrival times at the device (time.monotonic(), s) and TPDO frames sent, for the timing statistics
        self.sync_times = array.array("d")
        self.frames_sent = 0
        self.silence_after = silence_after
        self.fault_after, self.fault_code = fault_after, fault_code
        #: answer each SYNC this much later (a slow device; served by :meth:`serve` only)
        self.reply_delay = reply_delay_ms / 1000.0
        self._due: collections.deque = collections.deque()   # (time.monotonic() due, COB-ID, data)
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
        """Open ``bus_config``'s bus and serve it from a ``can.Notifier`` thread."""
        import can

        net = self._network_on(can.Bus(**self.bus_config))
        net.NOTIFIER_CYCLE = 0.05
        net.connect()
        self._boot()
        return self

    def serve(self, bus, control: socket.socket | None = None) -> None:
        """Serve ``bus`` from this thread until ``control`` closes or asks to stop (see
        :class:`EmulatorProcess` for the requests). No notifier thread: each frame is
        dispatched as soon as ``select`` reports it."""
        net = self._network_on(bus)
        self._boot()
        fds = [bus.fileno()] + ([control.fileno()] if control is not None else [])
        try:
            while self._network is not None:
                wait = 1.0 if not self._due else max(0.0, self._due[0][0] - time.monotonic())
                r, _, _ = select.select(fds, (), (), wait)
                while self._due and self._due[0][0] <= time.monotonic():
                    _, cob, data = self._due.popleft()
                    net.send_message(cob, data)
                if bus.fileno() in r:
                    while (msg := bus.recv(0.0)) is not None:
                        net.notify(msg.arbitration_id, msg.data, msg.timestamp)
                    if getattr(bus, "peer_closed", False):   # the driver closed its end
                        if control is None:
                            break
                        fds.remove(bus.fileno())           # still answer requests until asked to stop
                if control is not None and control.fileno() in r:
                    req = control.recv(1 << 16)
                    if not req:
                        break
                    reply = self._request(json.loads(req))
                    control.send(json.dumps(reply).encode())
                    if reply.get("stopped"):
                        break
        finally:
            self._network = None
            bus.shutdown()

    def _request(self, req: dict) -> dict:
        """One control request of :class:`EmulatorProcess` → its JSON reply."""
        op = req.get("op")
        try:
            if op == "stop":
                return {"stopped": True}
            if op == "silence":
                self.silence(bool(req.get("on", True)))
                return {}
            if op == "fault":
                self.inject_fault(req["node"], int(req.get("code", 0x2310)))
                return {}
            if op == "set_state":
                self.set_state(req["node"], req["state"])
                return {}
            if op == "state":
                return {"value": self.device_state(req["node"])}
            if op == "raw":
                dev = self._device(req["node"])
                return {"value": dev.raw(int(req["index"]), int(req.get("sub", 0)))}
            if op == "tpdo_signals":
                return {"value": [[e.signal for e in p.entries] for p, _ in self._device(req["node"]).tpdos]}
            if op == "commands":
                return {"value": [list(c) for c in list(self.commands)[-int(req.get("n", 1)):]]}
            if op == "syncs":
                return {"value": self.syncs}
            if op == "timing":
                return {"value": self.timing()}
            if op == "true_outputs":
                return {"value": self.stepper.true_outputs().tolist()}
            return {"error": f"unknown request {op!r}"}
        except (KeyError, StopIteration, ValueError) as exc:
            return {"error": f"{op}: {type(exc).__name__}: {exc}"}

    def _network_on(self, bus):
        import canopen

        net = canopen.Network(bus)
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
        return net

    def _boot(self) -> None:
        for dev in self._devices:   # boot-up: INITIALISING → PRE-OPERATIONAL
            dev.local.nmt.state = "PRE-OPERATIONAL"
            self._network.send_message(0x700 + dev.map.node_id, [0])
        if self.fault_after == 0:
            self._first_amplifier().go_fault(self.fault_code)

    def _first_amplifier(self) -> "_Device":
        return next(d for d in self._devices if d.map.profile == "cia402")

    def stop(self) -> None:
        net, self._network = self._network, None
        if net is not None and net.notifier is not None:
            net.disconnect()

    def __enter__(self) -> "CanEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- fault injection
    def silence(self, on: bool = True) -> None:
        """Stop (or resume) transmitting: the devices go quiet but still listen."""
        self.silent = on

    def timing(self) -> dict[str, Any]:
        """SYNC intervals at the device (µs percentiles, over every SYNC so far) and frames sent."""
        t = np.frombuffer(self.sync_times, dtype=float)
        d = np.diff(t) * 1e6 if len(t) > 1 else np.zeros(1)
        p50, p99, p999 = np.percentile(d, [50, 99, 99.9])
        return {"syncs": self.syncs, "frames_sent": self.frames_sent, "sync_p50_us": float(p50),
                "sync_p99_us": float(p99), "sync_p999_us": float(p999), "sync_max_us": float(d.max())}

    def _device(self, node: str) -> "_Device":
        return next(d for d in self._devices if d.map.name == node)

    def inject_fault(self, node: str, code: int = 0x2310) -> None:
        """Put an amplifier into the CiA 402 fault state with error code ``code`` (0x603F), and send
        its EMCY; cleared by a fault reset (a rising edge of controlword bit 7), which sends the
        error-reset EMCY (code 0x0000)."""
        self._device(node).go_fault(code)

    def set_state(self, node: str, state: str) -> None:
        """Move an amplifier to a CiA 402 state by itself (``"switch on disabled"``: the STO input
        lost; ``"quick stop active"``: its quick-stop input), as a drive does without a controlword."""
        if state not in cm.STATUSWORD:
            raise ValueError(f"state {state!r}: one of {', '.join(cm.STATUSWORD)}")
        self._device(node).state = state

    def device_state(self, node: str) -> str:
        d = self._device(node)
        return "fault" if d.fault else d.state

    # ---- bus handlers (notifier thread)
    def _on_nmt(self, can_id: int, data: bytearray, ts: float) -> None:
        cmd, nid = data[0], data[1]
        for dev in self._devices:
            if nid not in (0, dev.map.node_id):
                continue
            if cmd == cm.NMT_START:
                dev.rebuild_pdos()
                dev.sync_dlc = 1 if dev.raw(0x1019) else 0
                dev.sync_dlc_reported = False
                dev.operational = True
            elif cmd in (cm.NMT_STOP, cm.NMT_PRE_OPERATIONAL):
                dev.operational = False
            elif cmd in (cm.NMT_RESET_NODE, cm.NMT_RESET_COMMUNICATION):
                dev.operational = False
                if cmd == cm.NMT_RESET_NODE:
                    dev.state = "switch on disabled" if dev.map.profile == "cia402" else "n/a"
                self._network.send_message(0x700 + dev.map.node_id, [0])
                dev.local.nmt.state = "PRE-OPERATIONAL"   # the library's slave stays INITIALISING otherwise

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
        self.sync_times.append(time.monotonic())
        st = self.stepper
        if self.syncs > 0:
            for j, sig in enumerate(self.inputs):
                dev = self._owner.get(sig)
                self.u[j] = self._latched[sig] if dev is not None and dev.enabled else 0.0
            st.apply(float(self.u[0]) if self.rig.kind == "flexible_arm" else self.u)
        self.syncs += 1
        if self.fault_after and self.syncs == self.fault_after:
            self._first_amplifier().go_fault(self.fault_code)
        if self.silence_after is not None and self.syncs > self.silence_after:
            self.silent = True
        y = st.measure()
        if self.silent:
            return
        values = dict(zip(self.outputs, y.tolist()))
        if self.rig.kind == "flexible_arm":
            values["motor_velocity"] = values["theta_dot"]
        values["sync_counter"] = data[0] if len(data) else 0   # echoed in a TPDO that maps it
        net = self._network
        if net is None:   # stopping
            return
        for dev in self._devices:
            if not dev.operational:
                continue
            if len(data) != dev.sync_dlc and not dev.sync_dlc_reported:   # CiA 301: 0x1019 and the SYNC disagree
                dev.sync_dlc_reported = True
                dev.emcy(0x8240)
            values["statusword"] = dev.statusword
            for pdo, buf in dev.tpdos:
                pdo.encode([values.get(e.signal, 0.0) for e in pdo.entries], buf)
                if self.reply_delay > 0:
                    self._due.append((self.sync_times[-1] + self.reply_delay, pdo.cob_id, bytes(buf[:pdo.size])))
                else:
                    net.send_message(pdo.cob_id, buf[:pdo.size])
                self.frames_sent += 1


# --------------------------------------------------------------------------- in its own process
def default_priority() -> int:
    """One above this process's real-time priority, else 51 (one above the loop's default 50)."""
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            return min(99, os.sched_getparam(0).sched_priority + 1)
    except (OSError, AttributeError):
        pass
    return 51


def _set_priority(priority: int) -> str:
    """Best effort: SCHED_FIFO at ``priority`` (0: SCHED_OTHER), else the scheduler inherited; say which."""
    try:
        if priority == 0:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            return "SCHED_OTHER"
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError):
        try:
            return {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(os.sched_getscheduler(0), "SCHED_OTHER")
        except (OSError, AttributeError):
            return "SCHED_OTHER"


def _child(cfg: dict, rig: Rig | None, can_sock: socket.socket, ctl: socket.socket) -> int:
    """The emulator process's work: build the devices, say ready (or why not), serve."""
    import gc
    import signal

    from drivers.canpair import PairBus

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C reaches the process group: the parent decides
    cfg = dict(cfg)
    try:
        if rig is None:
            from plant.rig import loads_rig

            rig = loads_rig(cfg["rig_toml"])
        priority = cfg.pop("priority", None)
        priority = default_priority() if priority is None else priority
        emu = CanEmulator(rig, {}, **{k: v for k, v in cfg.items() if k != "rig_toml"})
        bus = PairBus("emulator", sock=can_sock)
    except Exception as exc:   # the parent reports it as the driver's open error
        ctl.send(json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode())
        return 1
    sched = _set_priority(priority)
    gc.freeze()   # the plant's and canopen's objects are never collected: no pause scans them
    ctl.send(json.dumps({"ready": True, "pid": os.getpid(), "scheduler": sched}).encode())
    emu.serve(bus, ctl)
    return 0


def serve_main(argv: list[str] | None = None) -> int:
    """Entry of a spawned emulator process: ``serve_main([can_fd, control_fd])``; the
    configuration arrives as the first message on the control socket."""
    can_fd, ctl_fd = (int(a) for a in (argv if argv is not None else sys.argv[1:3]))
    ctl = socket.socket(fileno=ctl_fd)
    cfg = json.loads(ctl.recv(1 << 20) or b"null")
    if cfg is None:
        return 0
    return _child(cfg, None, socket.socket(fileno=can_fd), ctl)


def _reap(pid: int, timeout: float) -> int | None:
    """Wait for child ``pid`` to exit (SIGKILL after ``timeout``); its exit status."""
    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        fd = None
    try:
        if fd is not None and not select.select((fd,), (), (), timeout)[0]:
            os.kill(pid, 9)
        _, status = os.waitpid(pid, 0)
        return os.waitstatus_to_exitcode(status)
    except ChildProcessError:
        return None
    finally:
        if fd is not None:
            os.close(fd)


class EmulatorProcess:
    """The device emulator in a child process, on a socket-pair bus (:mod:`drivers.canpair`).

    :meth:`start` creates the child, waits for it to say ready (plant kernels
    loaded) and returns this process's end of the bus. The child is a
    ``fork`` of this process when only one thread runs here (the loop
    process opens its driver before it starts its other threads): it inherits
    the imported modules and the loaded numba kernels and is ready in
    milliseconds. With other threads running a fork could inherit a lock held
    by one of them, so then it is spawned fresh (``python -c
    'drivers.emulator.serve_main()'`` with the two sockets' file descriptors,
    the rig and options sent as JSON; seconds of imports). The other methods
    are requests over the control socket,
    answered between two frames (for tests and rehearsals; not for the hot
    path). A request is answered after every frame sent before it (the child
    takes the frames queued on the bus before it reads the control socket), so
    a test never waits for the emulator to catch up. The child ends when asked (:meth:`stop`), when either socket closes
    (this process exited, even by ``kill -9``), and is killed after a timeout.

    Parameters: as :class:`CanEmulator`; ``priority``: ask for SCHED_FIFO at
    this priority (None: :func:`default_priority`); ``start_timeout_s``: the
    child's start-up (Python, numpy, the plant's kernels) must finish in this.
    """

    def __init__(self, rig: Rig, *, map_file: str | None = None, effects: list[str] | tuple[str, ...] = (),
                 seed: int | None = None, noise: bool = True, silence_after: int | None = None,
                 reply_delay_ms: float = 0.0, fault_after: int | None = None, fault_code: int = 0x2310,
                 priority: int | None = None, start_timeout_s: float = 20.0):
        from plant.rig import dumps_rig

        self.rig = rig
        self._cfg = {"rig_toml": dumps_rig(rig), "map_file": map_file, "effects": list(effects), "seed": seed,
                     "noise": noise, "silence_after": silence_after, "reply_delay_ms": reply_delay_ms,
                     "fault_after": fault_after, "fault_code": fault_code, "priority": priority}
        self.start_timeout_s = start_timeout_s
        self.pid: int | None = None
        self.returncode: int | None = None
        self.bus = None
        self._ctl: socket.socket | None = None
        self._lock = threading.Lock()
        self.info: dict[str, Any] = {}

    def start(self):
        """Create the child and return this side's bus (a :class:`drivers.canpair.PairBus`)."""
        from drivers.canpair import pair

        bus, far = pair("driver")
        ctl, ctl_far = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._ctl, self.bus = ctl, bus
        try:
            if threading.active_count() == 1 and hasattr(os, "fork"):
                self._fork(far, ctl_far)
            else:
                self._spawn(far, ctl_far)
            ctl.settimeout(self.start_timeout_s)
            try:
                reply = json.loads(ctl.recv(1 << 16) or b'{"error": "the emulator process exited at start"}')
            except socket.timeout:
                reply = {"error": f"the emulator process was not ready within {self.start_timeout_s:g} s"}
            ctl.settimeout(None)
            if "error" in reply:
                raise RuntimeError(f"device emulator: {reply['error']}")
        except BaseException:
            self.stop()
            raise
        self.info = reply
        return bus

    def _fork(self, far: socket.socket, ctl_far: socket.socket) -> None:
        pid = os.fork()
        if pid == 0:   # the child: never return into the parent's code
            code = 1
            try:
                self.bus._sock.close()
                self._ctl.close()
                code = _child(self._cfg, self.rig, far, ctl_far)
            except BaseException:
                log.exception("device emulator process failed")
            finally:
                os._exit(code)
        far.close()
        ctl_far.close()
        self.pid = pid
        self.info["start"] = "fork"

    def _spawn(self, far: socket.socket, ctl_far: socket.socket) -> None:
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", "import sys; from drivers.emulator import serve_main; "
                                       "sys.exit(serve_main())", str(far.fileno()), str(ctl_far.fileno())],
                pass_fds=(far.fileno(), ctl_far.fileno()), env=env, stdin=subprocess.DEVNULL, cwd=root)
        finally:
            far.close()
            ctl_far.close()
        self.pid = proc.pid
        self._ctl.send(json.dumps(self._cfg).encode())
        self.info["start"] = "spawn"

    def _call(self, op: str, **kw: Any) -> Any:
        with self._lock:
            if self._ctl is None:
                raise RuntimeError("device emulator: not running")
            self._ctl.settimeout(10.0)
            self._ctl.send(json.dumps({"op": op, **kw}).encode())
            reply = json.loads(self._ctl.recv(1 << 20) or b'{"error": "the emulator process is gone"}')
        if "error" in reply:
            raise RuntimeError(f"device emulator: {reply['error']}")
        return reply.get("value")

    # ---- the same fault injection and inspection as CanEmulator, by request
    def silence(self, on: bool = True) -> None:
        self._call("silence", on=on)

    def inject_fault(self, node: str, code: int = 0x2310) -> None:
        self._call("fault", node=node, code=code)

    def device_state(self, node: str) -> str:
        return self._call("state", node=node)

    def set_state(self, node: str, state: str) -> None:
        self._call("set_state", node=node, state=state)

    def raw(self, node: str, index: int, sub: int = 0) -> int:
        """A device's object-dictionary value (raw integer)."""
        return self._call("raw", node=node, index=index, sub=sub)

    def tpdo_signals(self, node: str) -> list[list[str]]:
        """The signals of each TPDO the device transmits, from its own mapping parameters."""
        return self._call("tpdo_signals", node=node)

    def commands(self, n: int = 1) -> list[tuple[int, str, float]]:
        """The last ``n`` commands received: (SYNC count, signal, value)."""
        return [tuple(c) for c in self._call("commands", n=n)]

    @property
    def syncs(self) -> int:
        return self._call("syncs")

    def true_outputs(self) -> list[float]:
        return self._call("true_outputs")

    def timing(self) -> dict[str, Any]:
        """:meth:`CanEmulator.timing` of the child."""
        return self._call("timing")

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the child to end, wait for it (kill it after ``timeout``); idempotent."""
        ctl, self._ctl = self._ctl, None
        if ctl is not None:
            try:
                ctl.settimeout(timeout)
                ctl.send(b'{"op": "stop"}')
                ctl.recv(1 << 16)
            except OSError:
                pass
            ctl.close()
        pid, self.pid = self.pid, None
        if pid is not None:
            self.returncode = _reap(pid, timeout)
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
