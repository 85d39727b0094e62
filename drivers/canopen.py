"""``canopen``: a CiA 402 amplifier (cyclic synchronous torque) and a CiA 401 DAQ
on any python-can interface.

Per loop cycle (the server is the SYNC producer)::

    read():  send SYNC → collect every mapped TPDO (amplifier: statusword,
             position 0x6064, velocity 0x606C; DAQ: 3 strains + tachometer)
             until all arrived or the response timeout passed
    write(): send the RPDO(s): controlword 0x6040 + target torque 0x6071,
             applied by the device at the next SYNC

The cyclic frames go straight through the python-can bus, packed by the pure
codec :mod:`drivers.canopen_map` into preallocated buffers; the ``canopen``
package does the acyclic work at open and close (NMT, SDO configuration of
the mode of operation and the PDO parameters, the CiA 402 enable sequence).

Watchdog input: a node whose TPDOs do not arrive for a SYNC, or a failed send
(bus-off, no buffer space), makes the measurement ``fresh = False``; the loop
stops with ``driver-timeout`` after ``loop.watchdog_cycles`` such cycles in a
row. An amplifier reporting the CiA 402 *fault* state sets ``fault``.

The mapping and scaling are read from ``map_file`` (default:
``drivers/canopen_map.toml``); docs/canopen.md documents the wiring. Any
python-can interface works by configuration (``interface``, ``channel``,
``bitrate``, ``bus_options``). With ``emulator`` set, the device emulator
(:mod:`drivers.emulator`) is started inside the loop process on its own
thread: the way to use python-can's in-process ``virtual`` interface.
"""

from __future__ import annotations

import struct
import time
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from drivers import canopen_map as cm
from drivers.base import Command, Driver, DriverError, DriverOptions, Health, Measurement, n_outputs
from plant.errors import InputError
from plant.rig import Rig


class EmulatorOptions(DriverOptions):
    """The in-process device emulator (see :mod:`drivers.emulator`)."""

    effects: list[str] = Field(default_factory=list, max_length=16, description="hidden effects of the emulated plant")
    seed: int | None = Field(None, ge=0)
    noise: bool = True
    silence_after: int | None = Field(None, ge=1, description="fault injection: go silent after this many SYNCs")


class CanopenOptions(DriverOptions):
    interface: str = Field("virtual", description="python-can interface: virtual, socketcan, pcan, kvaser, …")
    channel: str = Field("armlab", description="python-can channel (vcan0, can0, PCAN_USBBUS1, …)")
    bitrate: int | None = Field(None, gt=0, le=8_000_000, description="bit/s (None: the interface's setting)")
    bus_options: dict[str, str | int | float | bool] = Field(default_factory=dict,
                                                            description="extra python-can Bus keyword arguments")
    map_file: str | None = Field(None, description="mapping file (None: the built-in drivers/canopen_map.toml)")
    response_timeout_ms: float | None = Field(None, gt=0, le=100,
                                              description="wait for TPDOs after SYNC (None: 0.7 period)")
    sdo_timeout_s: float = Field(0.5, gt=0, le=10)
    emulator: EmulatorOptions | None = Field(None, description="start the device emulator in the loop process")

    @field_validator("interface")
    @classmethod
    def _known_interface(cls, v: str) -> str:
        import can

        if v not in can.VALID_INTERFACES:
            raise ValueError(f"unknown python-can interface; known: {', '.join(sorted(can.VALID_INTERFACES))}")
        return v


def _bus_config(o: CanopenOptions) -> dict[str, Any]:
    cfg: dict[str, Any] = {"interface": o.interface, "channel": o.channel, **o.bus_options}
    if o.bitrate is not None:
        cfg["bitrate"] = o.bitrate
    return cfg


class CanopenDriver(Driver):
    """CiA 402 amplifier(s) + CiA 401 DAQ over CANopen, SYNC-driven."""

    Options = CanopenOptions
    summary = "CANopen: CiA 402 amplifier (cyclic synchronous torque) + CiA 401 DAQ, any python-can interface"

    def __init__(self, rig: Rig, options: CanopenOptions | None = None):
        super().__init__(rig, options)
        self._ny = n_outputs(rig)
        self._map: cm.CanMap | None = None
        self._bus = None
        self._emu = None
        self._syncs = 0
        self._missed = 0
        self._late = 0
        self._state = "closed"
        self._detail = ""

    @staticmethod
    def _n_gauges(rig: Rig) -> int:
        return len(rig.gauges.positions) if rig.kind == "flexible_arm" else 3

    @classmethod
    def check(cls, rig: Rig, options: CanopenOptions) -> None:
        cm.load_map(options.map_file, rig.kind, cls._n_gauges(rig))
        if options.emulator is not None:
            from plant.simulate import truth_for

            truth_for(rig, options.emulator.effects)

    @property
    def emulator(self):
        """The in-process emulator (None unless the ``emulator`` option is set)."""
        return self._emu

    # ---- open / close
    def _open(self) -> None:
        import can
        import canopen

        o = self.options
        self._map = m = cm.load_map(o.map_file, self.rig.kind, self._n_gauges(self.rig))
        cfg = _bus_config(o)
        if o.emulator is not None:
            e = o.emulator
            from drivers.emulator import CanEmulator

            self._emu = CanEmulator(
                self.rig, cfg, map_file=o.map_file, effects=e.effects, seed=e.seed, noise=e.noise,
                silence_after=e.silence_after).start()
        try:
            self._bus = can.Bus(**cfg)
        except Exception as exc:
            self._stop_emulator()
            raise DriverError(f"canopen: cannot open python-can bus {cfg}: {exc}") from exc
        net = canopen.Network(self._bus)
        net.NOTIFIER_CYCLE = 0.02
        try:
            net.connect()
            self._configure(net, m)
        except Exception:
            self._shutdown_bus(net)
            raise
        net.notifier.stop(1.0)     # from here on the loop owns the bus: raw frames only
        self._build_cyclic(m)
        while self._bus.recv(0.0) is not None:
            pass
        self._state = "open"

    def _configure(self, net, m: cm.CanMap) -> None:
        import canopen

        nodes = {}
        for nd in m.nodes:
            rn = canopen.RemoteNode(nd.node_id, canopen.ObjectDictionary())
            net.add_node(rn)
            rn.sdo.RESPONSE_TIMEOUT = self.options.sdo_timeout_s
            nodes[nd.name] = rn
        net.send_message(0, cm.nmt_frame(cm.NMT_PRE_OPERATIONAL))

        def sdo_write(nd, index, sub, typ, value):
            try:
                nodes[nd.name].sdo.download(index, sub, struct.pack("<" + cm.TYPES[typ][0], value))
            except Exception as exc:
                raise DriverError(f"canopen: node {nd.name!r} (id {nd.node_id}): SDO write 0x{index:04X}:{sub:02X} "
                                  f"failed ({exc}); check wiring, bitrate and node id") from exc

        def sdo_read(nd, index, sub, typ):
            try:
                data = nodes[nd.name].sdo.upload(index, sub)
            except Exception as exc:
                raise DriverError(f"canopen: node {nd.name!r} (id {nd.node_id}): SDO read 0x{index:04X}:{sub:02X} "
                                  f"failed ({exc})") from exc
            return struct.unpack_from("<" + cm.TYPES[typ][0], data)[0]

        for nd in m.nodes:
            for w in nd.sdo:
                sdo_write(nd, w.index, w.subindex, w.type, w.value)
            if m.configure_pdos:       # CiA 301 §7.4.8: disable, clear, map, count, enable
                for comm, mapping, pdos in ((0x1400, 0x1600, nd.rpdos), (0x1800, 0x1A00, nd.tpdos)):
                    for p in pdos:
                        n = p.number - 1
                        sdo_write(nd, comm + n, 1, "u32", 0x80000000 | p.cob_id)
                        sdo_write(nd, comm + n, 2, "u8", 1)
                        sdo_write(nd, mapping + n, 0, "u8", 0)
                        for k, mv in enumerate(p.mapping_values(), start=1):
                            sdo_write(nd, mapping + n, k, "u32", mv)
                        sdo_write(nd, mapping + n, 0, "u8", len(p.entries))
                        sdo_write(nd, comm + n, 1, "u32", p.cob_id)
        net.send_message(0, cm.nmt_frame(cm.NMT_START))
        for nd in m.nodes:
            if nd.profile != "cia402":
                continue
            for cw, want in ((cm.CW_SHUTDOWN, "ready to switch on"), (cm.CW_SWITCH_ON, "switched on"),
                             (cm.CW_ENABLE_OPERATION, "operation enabled")):
                sdo_write(nd, 0x6040, 0, "u16", cw)
                deadline = time.monotonic() + self.options.sdo_timeout_s
                while (got := cm.statusword_state(sdo_read(nd, 0x6041, 0, "u16"))) != want:
                    if time.monotonic() > deadline:
                        raise DriverError(f"canopen: amplifier {nd.name!r} (id {nd.node_id}) is {got!r} after "
                                          f"controlword 0x{cw:04X}; expected {want!r}")
                    time.sleep(0.002)
            mode = sdo_read(nd, 0x6061, 0, "i8")
            if mode != cm.MODE_CYCLIC_SYNC_TORQUE:
                raise DriverError(f"canopen: amplifier {nd.name!r} reports mode {mode} (0x6061); "
                                  f"cyclic synchronous torque ({cm.MODE_CYCLIC_SYNC_TORQUE}) is needed")

    def _build_cyclic(self, m: cm.CanMap) -> None:
        import can

        inputs, outputs = cm.required_signals(self.rig.kind, self._n_gauges(self.rig))
        slot_y = {s: i for i, s in enumerate(outputs)}
        aux: dict[str, int] = {}
        self._tpdo = {}             # cob → (pdo, slots, bit, node index)
        bit = 0
        for ni, nd in enumerate(m.nodes):
            for p in nd.tpdos:
                slots = []
                for e in p.entries:
                    key = f"{nd.name}.{e.signal}" if e.signal in cm.NODE_SIGNALS else e.signal
                    if key in slot_y:
                        slots.append(slot_y[key])
                    else:
                        slots.append(aux.setdefault(key, self._ny + len(aux)))
                self._tpdo[p.cob_id] = (p, slots, 1 << bit, ni)
                bit += 1
        self._all = (1 << bit) - 1
        self._vals = np.zeros(self._ny + len(aux))
        self._aux = aux
        self._m = Measurement(self._vals[:self._ny])
        self._status_slots = [(nd.name, aux.get(f"{nd.name}.statusword", -1)) for nd in m.nodes
                              if nd.profile == "cia402"]
        self._node_bits = [sum(b for (_, _, b, n) in self._tpdo.values() if n == ni) for ni in range(len(m.nodes))]
        self._node_missed = [0] * len(m.nodes)
        self._sync_msg = can.Message(arbitration_id=m.sync_cob_id, data=b"", is_extended_id=False)
        self._rpdo = []             # (message, pdo, sources)
        u_index = {s: j for j, s in enumerate(inputs)}
        for nd in m.nodes:
            for p in nd.rpdos:
                msg = can.Message(arbitration_id=p.cob_id, data=bytearray(p.size), is_extended_id=False)
                src = [(-1, e) if e.signal == "controlword" else (u_index.get(e.signal, -2), e) for e in p.entries]
                self._rpdo.append((msg, p, src))
        self._raws = [[0] * len(p.entries) for _, p, _ in self._rpdo]
        period = self.rig.sampling.period
        to = self.options.response_timeout_ms
        self._timeout = to / 1000.0 if to is not None else 0.7 * period

    def _send_rpdos(self, u: np.ndarray, controlword: int) -> None:
        bus = self._bus
        for (msg, pdo, src), raws in zip(self._rpdo, self._raws):
            for i, (j, e) in enumerate(src):
                raws[i] = controlword if j == -1 else (e.to_raw(float(u[j])) if j >= 0 else 0)
            pdo.encode_raw(raws, msg.data)
            bus.send(msg)

    def _close(self) -> None:
        try:
            if self._bus is not None and self._map is not None and hasattr(self, "_rpdo"):
                zero = np.zeros(len(self.rig.input_channels))
                for cw in (cm.CW_ENABLE_OPERATION, cm.CW_SHUTDOWN):   # zero torque applied, then disabled
                    self._send_rpdos(zero, cw)
                    self._bus.send(self._sync_msg)
                    time.sleep(min(0.01, self._timeout))
                import can

                self._bus.send(can.Message(arbitration_id=0, data=cm.nmt_frame(cm.NMT_PRE_OPERATIONAL),
                                           is_extended_id=False))
        except Exception:   # closing a dead bus: nothing more can be said to the devices
            pass
        finally:
            self._shutdown_bus(None)
            self._state = "closed"

    def _shutdown_bus(self, net) -> None:
        if net is not None and net.notifier is not None:
            net.notifier.stop(1.0)
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
        self._stop_emulator()

    def _stop_emulator(self) -> None:
        if self._emu is not None:
            self._emu.stop()
            self._emu = None

    # ---- the cycle
    def _take(self, msg) -> int:
        hit = self._tpdo.get(msg.arbitration_id)
        if hit is None:
            return 0
        pdo, slots, bit, _ = hit
        pdo.decode_into(msg.data, self._vals, slots)
        return bit

    def read(self) -> Measurement:
        import can

        bus, m = self._bus, self._m
        if bus is None:
            raise DriverError("canopen driver: read() before open()")
        while (msg := bus.recv(0.0)) is not None:   # frames that came too late for the last cycle
            if self._take(msg):
                self._late += 1
        self._syncs += 1
        try:
            bus.send(self._sync_msg)
        except can.CanError as exc:
            self._state, self._detail = "bus-off", f"SYNC not sent: {exc}"
            m.fresh = False
            self._missed += 1
            return m
        pending = self._all
        deadline = time.monotonic() + self._timeout
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = bus.recv(left)
            if msg is None:
                break
            pending &= ~self._take(msg)
        m.fresh = pending == 0
        m.t = time.monotonic()
        if pending:
            self._missed += 1
            for ni, b in enumerate(self._node_bits):
                self._node_missed[ni] = self._node_missed[ni] + 1 if pending & b else 0
            self._state = "stale"
        else:
            for ni in range(len(self._node_missed)):
                self._node_missed[ni] = 0
            self._state = "open"
        m.fault = None
        for name, s in self._status_slots:
            if s >= 0 and cm.statusword_state(int(self._vals[s])) == "fault":
                m.fault = f"amplifier {name!r} reports the CiA 402 fault state (statusword 0x{int(self._vals[s]):04X})"
                self._state = "fault"
        return m

    def write(self, command: Command) -> None:
        import can

        if self._bus is None:
            raise DriverError("canopen driver: write() before open()")
        try:
            self._send_rpdos(command.u, cm.CW_ENABLE_OPERATION)
        except can.CanError as exc:
            self._state, self._detail = "bus-off", f"RPDO not sent: {exc}"

    def health(self) -> Health:
        if self._bus is None:
            return Health(False, "closed")
        silent = [nd.name for nd, k in zip(self._map.nodes, self._node_missed) if k]
        detail = self._detail or (f"silent for the last SYNC(s): {', '.join(silent)}" if silent else "")
        counters: dict[str, Any] = {"syncs": self._syncs, "missed": self._missed, "late_frames": self._late}
        counters.update({f"{nd.name}_missed_in_row": k for nd, k in zip(self._map.nodes, self._node_missed)})
        return Health(self._state == "open", self._state, detail, counters)

    def aux(self, signal: str) -> float:
        """Last value of a mapped signal outside y (``"motor_velocity"``, ``"amplifier.statusword"``)."""
        try:
            return float(self._vals[self._aux[signal]])
        except KeyError:
            raise InputError(f"signal {signal!r} is not mapped; mapped: {', '.join(self._aux)}") from None
