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
package does the acyclic work at open (:mod:`drivers.canopen_bringup`: NMT
reset and boot-up, 0x1000/0x1018/0x6502 checks, the mode 0x6060/0x6061, the
PDO parameters, the heartbeat 0x1017, the CiA 402 enable sequence) and close.

Watchdog input: a node whose TPDOs do not arrive for a SYNC, or a failed send
(bus-off, no buffer space), makes the measurement ``fresh = False``; the loop
stops with ``driver-timeout`` after ``loop.watchdog_cycles`` such cycles in a
row. An amplifier reporting the CiA 402 *fault* state sets ``fault``, as does
a fault EMCY, and a node whose heartbeat leaves NMT operational or stops for
``heartbeat_timeout_ms``.

The mapping and scaling are read from ``map_file`` (default:
``drivers/canopen_map.toml``); docs/canopen.md documents the wiring. Any
python-can interface works by configuration (``interface``, ``channel``,
``bitrate``, ``bus_options``). With ``emulator`` set, the device emulator
(:class:`drivers.emulator.EmulatorProcess`) is started in a child process of
its own and the driver talks to it over a socket-pair bus
(:mod:`drivers.canpair`) instead of ``interface``/``channel``: the emulator
never runs on the loop process's GIL (docs/canopen.md says why).
"""

from __future__ import annotations

import logging
import struct
import time
from typing import Any

import numpy as np
from pydantic import Field, field_validator, model_validator

from drivers import canopen_bringup as cb
from drivers import canopen_faults as cf
from drivers import canopen_map as cm
from drivers import emcy as em
from drivers.base import Command, Driver, DriverError, DriverOptions, Health, Measurement, n_outputs
from plant.errors import InputError
from plant.rig import Rig

log = logging.getLogger(__name__)


class EmulatorOptions(DriverOptions):
    """The device emulator, run in its own process (see :mod:`drivers.emulator`)."""

    effects: list[str] = Field(default_factory=list, max_length=16, description="hidden effects of the emulated plant")
    seed: int | None = Field(None, ge=0)
    noise: bool = True
    silence_after: int | None = Field(None, ge=1, description="fault injection: go silent after this many SYNCs")
    map_file: str | None = Field(None, description="the emulated devices' factory mapping (None: the driver's "
                                                   "map_file); differs from the driver's to rehearse configure_pdos")
    reply_delay_ms: float = Field(0.0, ge=0, le=1000, description="fault injection: answer each SYNC this much later "
                                                                  "(a slow device), ms")
    fault_after: int | None = Field(None, ge=0, description="fault injection: the first amplifier goes to the CiA "
                                    "402 fault state after this many SYNCs (0: it boots in fault), sends an EMCY "
                                    "with fault_code and holds it in 0x603F until a fault reset (controlword bit 7 "
                                    "rising edge)")
    fault_code: int = Field(0x2310, ge=0x1000, le=0xFFFF, description="the injected fault's error code "
                            "(0x2310 continuous over-current, 0x3210 DC-link over-voltage, 0x4310 drive temperature …)")
    priority: int | None = Field(None, ge=0, le=99, description="SCHED_FIFO priority of the emulator process, best "
                                 "effort (0: SCHED_OTHER; None: one above the opening process's real-time priority, "
                                 "else 51, one above the loop's default: it stands in for hardware, which never "
                                 "waits for a CPU)")
    start_timeout_s: float = Field(20.0, gt=0, le=120, description="the emulator process must be ready in this")
    stats_file: str | None = Field(None, description="at close, write the run's timing statistics (SYNC intervals "
                                                     "at the device, stale cycles, late and lost frames) here, JSON")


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
    boot_timeout_s: float = Field(5.0, gt=0, le=60, description="each node's boot-up message must follow the NMT "
                                  "reset communication within this")
    heartbeat_ms: int = Field(100, ge=0, le=10000, description="heartbeat producer time written to each node's "
                              "0x1017, ms; the driver supervises it: a node whose heartbeat leaves NMT operational, or "
                              "that sends none for heartbeat_timeout_ms, is a fault. 0: no heartbeat")
    heartbeat_timeout_ms: int = Field(1000, gt=0, le=60000, description="heartbeat consumer time, ms (at least twice "
                                      "heartbeat_ms; generous because the cycle's TPDOs already show a dead node)")
    emulator: EmulatorOptions | None = Field(None, description="start the device emulator in a process of its own "
                                                               "(interface and channel are then not used)")

    @field_validator("interface")
    @classmethod
    def _known_interface(cls, v: str) -> str:
        import can

        if v not in can.VALID_INTERFACES:
            raise ValueError(f"unknown python-can interface; known: {', '.join(sorted(can.VALID_INTERFACES))}")
        return v

    @model_validator(mode="after")
    def _consumer_after_producer(self) -> "CanopenOptions":
        if self.heartbeat_ms and self.heartbeat_timeout_ms < 2 * self.heartbeat_ms:
            raise ValueError(f"heartbeat_timeout_ms = {self.heartbeat_timeout_ms}: must be at least twice "
                             f"heartbeat_ms = {self.heartbeat_ms} (a consumer time shorter than two producer "
                             "periods fires on one late heartbeat)")
        return self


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
        self._received = 0
        self._stale_cycles = 0
        self._state = "closed"
        self._detail = ""

    @staticmethod
    def _n_gauges(rig: Rig) -> int:
        return len(rig.gauges.positions) if rig.kind == "flexible_arm" else 3

    @classmethod
    def check(cls, rig: Rig, options: CanopenOptions) -> None:
        m = cm.load_map(options.map_file, rig.kind, cls._n_gauges(rig))
        if options.bitrate is not None:   # the cyclic frames must fit in the period (docs/canopen.md)
            cm.check_bus_load(m, options.bitrate, rig.sampling.period)
        if options.emulator is not None:
            from plant.simulate import truth_for

            truth_for(rig, options.emulator.effects)

    @property
    def emulator(self):
        """The emulator process (:class:`drivers.emulator.EmulatorProcess`; None unless the
        ``emulator`` option is set)."""
        return self._emu

    # ---- open / close
    def _open(self) -> None:
        import canopen

        self._open_bus()
        m = self._map
        net = canopen.Network(self._bus)
        net.NOTIFIER_CYCLE = 0.02
        try:
            net.connect()
            o = self.options
            self.identities = cb.bring_up(net, m, sdo_timeout_s=o.sdo_timeout_s, boot_timeout_s=o.boot_timeout_s,
                                          heartbeat_ms=o.heartbeat_ms)
        except Exception:
            self._shutdown_bus(net)
            raise
        net.notifier.stop(1.0)     # from here on the loop owns the bus: raw frames only
        self._build_cyclic(m)
        while (msg := self._bus.recv(0.0)) is not None:
            self._take(msg)        # an EMCY sent during the bring-up is still kept
        try:
            self._anchor()
        except Exception:
            self._shutdown_bus(None)
            raise
        self._state = "open"

    def _open_bus(self) -> None:
        """Load the mapping and open the bus (or start the emulator and take its end of the pair)."""
        import can

        o = self.options
        self._map = cm.load_map(o.map_file, self.rig.kind, self._n_gauges(self.rig))
        cfg = _bus_config(o)
        if o.emulator is not None:
            e = o.emulator
            from drivers.emulator import EmulatorProcess

            self._emu = EmulatorProcess(self.rig, map_file=e.map_file or o.map_file, effects=e.effects, seed=e.seed, noise=e.noise,
                                        silence_after=e.silence_after, reply_delay_ms=e.reply_delay_ms,
                                        fault_after=e.fault_after, fault_code=e.fault_code, priority=e.priority,
                                        start_timeout_s=e.start_timeout_s)
            try:
                self._bus = self._emu.start()
            except Exception as exc:
                self._emu = None
                raise DriverError(f"canopen: {exc}") from exc
        else:
            try:
                self._bus = can.Bus(**cfg)
            except Exception as exc:
                raise DriverError(f"canopen: cannot open python-can bus {cfg}: {exc}") from exc

    def _anchor(self) -> None:
        """One SYNC, and every mapped TPDO must answer it within ``sdo_timeout_s``: a bring-up
        check (transmission type, mapping) and the start of the data-age count (:meth:`_take`)."""
        self.read()   # its fault (a statusword not yet received reads 0) is not this check's business
        deadline = time.monotonic() + self.options.sdo_timeout_s
        while min(self._answers) < self._syncs and self._length_fault is None:
            left = deadline - time.monotonic()
            msg = self._bus.recv(left) if left > 0 else None
            if msg is None:
                silent = sorted({self._node_names[self._tpdo_node[k]] for k, a in enumerate(self._answers)
                                 if a < self._syncs})
                raise DriverError(f"canopen: no TPDO from {', '.join(silent)} within {self.options.sdo_timeout_s:g} s "
                                  "of a SYNC: check the PDOs' transmission type (1: every SYNC) and COB-IDs")
            self._take(msg)
        if self._length_fault is not None:
            raise DriverError(f"canopen: {self._length_fault}")
        self._syncs = self._missed = self._stale_cycles = self._late = self._received = 0
        self._answers = [0] * len(self._answers)
        # heartbeats sent before NMT start (pre-operational) may still be queued: supervision starts here
        self._hb_last = [time.monotonic()] * len(self._hb_last)
        self._hb_fault.clear()
        self._left.clear()          # the anchor's first read saw statuswords not yet received (0)

    def _build_cyclic(self, m: cm.CanMap) -> None:
        import can

        inputs, outputs = cm.required_signals(self.rig.kind, self._n_gauges(self.rig))
        slot_y = {s: i for i, s in enumerate(outputs)}
        aux: dict[str, int] = {}
        self._tpdo = {}             # cob → (pdo, slots, TPDO index, node index)
        k = 0
        for ni, nd in enumerate(m.nodes):
            for p in nd.tpdos:
                slots = []
                for e in p.entries:
                    key = f"{nd.name}.{e.signal}" if e.signal in cm.NODE_SIGNALS else e.signal
                    if key in slot_y:
                        slots.append(slot_y[key])
                    else:
                        slots.append(aux.setdefault(key, self._ny + len(aux)))
                self._tpdo[p.cob_id] = (p, slots, k, ni)
                k += 1
        #: per TPDO, the number of the SYNC its last frame answers (its k-th frame answers the k-th SYNC)
        self._answers = [0] * k
        self._seen = [True] * k      # a frame of the TPDO since the last SYNC
        self._quiet = [0] * k        # whole SYNC intervals in a row without one
        self._tpdo_node = [ni for (_, _, _, ni) in sorted(self._tpdo.values(), key=lambda h: h[2])]
        self._vals = np.zeros(self._ny + len(aux))
        self._aux = aux
        self._m = Measurement(self._vals[:self._ny])
        self._status_slots = [(ni, nd.name, aux.get(f"{nd.name}.statusword", -1)) for ni, nd in enumerate(m.nodes)
                              if nd.profile == "cia402"]
        self._node_missed = [0] * len(m.nodes)
        self._node_age = [0] * len(m.nodes)
        self._node_names = {ni: nd.name for ni, nd in enumerate(m.nodes)}
        self._length_fault: str | None = None
        #: EMCY COB-ID → node index; per node, the last fault EMCY's text (cleared by an error-reset EMCY)
        self._emcy_cob = {em.EMCY_BASE + nd.node_id: ni for ni, nd in enumerate(m.nodes)}
        self._emcy_fault: dict[int, str] = {}
        self._emcy_count = 0
        #: heartbeat COB-ID → node index; per node the last heartbeat's time and, while its NMT state
        #: is not operational, the fault text (consumer time heartbeat_timeout_ms)
        hb = self.options.heartbeat_ms
        self._hb_cob = {0x700 + nd.node_id: ni for ni, nd in enumerate(m.nodes)} if hb else {}
        self._hb_timeout = self.options.heartbeat_timeout_ms / 1000.0
        self._hb_last = [time.monotonic()] * len(m.nodes)
        self._hb_fault: dict[int, str] = {}
        #: the SYNC; with a counter (0x1019 = N) its one data byte counts 1, 2 … N, 1 … (CiA 301 §7.2.5)
        self._ctr_n = m.sync_counter
        self._ctr = 0                # the last SYNC's counter (kept across the anchor's reset of _syncs)
        self._sync_msg = can.Message(arbitration_id=m.sync_cob_id, data=bytearray(1 if m.sync_counter else 0),
                                     is_extended_id=False)
        #: per TPDO, the slot of its sync_counter entry (the counter of the SYNC it answers), or −1
        self._cslot = [next((sl for e, sl in zip(p.entries, slots) if e.signal == "sync_counter"), -1)
                       for (p, slots, _, _) in sorted(self._tpdo.values(), key=lambda h: h[2])]
        self._rpdo = []             # (message, pdo, sources, node index)
        u_index = {s: j for j, s in enumerate(inputs)}
        for ni, nd in enumerate(m.nodes):
            for p in nd.rpdos:
                msg = can.Message(arbitration_id=p.cob_id, data=bytearray(p.size), is_extended_id=False)
                src = [(-1, e) if e.signal == "controlword" else (u_index.get(e.signal, -2), e) for e in p.entries]
                self._rpdo.append((msg, p, src, ni))
        self._raws = [[0] * len(p.entries) for _, p, _, _ in self._rpdo]
        #: amplifiers that left operation enabled in this run (node index → the state they went to):
        #: never re-enabled before the next open (a drive in quick stop active with option code 5-8
        #: would take controlword 0x0F as transition 16 back to operation enabled)
        self._left: dict[int, str] = {}
        self._zero_u = np.zeros(len(inputs))
        period = self.rig.sampling.period
        to = self.options.response_timeout_ms
        self._timeout = to / 1000.0 if to is not None else 0.7 * period

    def _send_rpdos(self, u: np.ndarray, controlword: int) -> None:
        """Every RPDO with ``u`` and ``controlword``; an amplifier that left operation enabled
        gets controlword 0x00 (disable voltage) instead."""
        bus, left = self._bus, self._left
        for (msg, pdo, src, ni), raws in zip(self._rpdo, self._raws):
            cw = cm.CW_DISABLE_VOLTAGE if ni in left else controlword
            for i, (j, e) in enumerate(src):
                raws[i] = cw if j == -1 else (e.to_raw(float(u[j])) if j >= 0 else 0)
            pdo.encode_raw(raws, msg.data)
            bus.send(msg)

    def _write_stats(self) -> None:
        """The ``emulator.stats_file`` JSON: the device's SYNC intervals and the driver's counters.

        ``lost_frames`` = TPDO frames the emulator sent − frames this driver received
        (in time or late), after taking what is still queued."""
        import json

        while (msg := self._bus.recv(0.02)) is not None:
            if self._take(msg) >= 0:
                self._late += 1
        out = dict(self._emu.timing())
        out.update(cycles=self._syncs, not_fresh_cycles=self._missed, stale_cycles=self._stale_cycles,
                   stale_fraction=self._stale_cycles / max(1, self._syncs),
                   one_cycle_old_fraction=(self._missed - self._stale_cycles) / max(1, self._syncs),
                   late_frames=self._late, frames_received=self._received,
                   lost_frames=out["frames_sent"] - self._received)
        with open(self.options.emulator.stats_file, "w", encoding="utf-8") as f:
            json.dump(out, f)

    def _close(self) -> None:
        if self._emu is not None and self.options.emulator.stats_file and hasattr(self, "_rpdo"):
            try:
                self._write_stats()
            except Exception as exc:   # statistics must never keep the devices from being shut down
                log.warning("canopen: could not write the statistics: %s", exc)
        try:
            if self._bus is not None and self._map is not None and hasattr(self, "_rpdo"):
                zero = np.zeros(len(self.rig.input_channels))
                for cw in (cm.CW_ENABLE_OPERATION, cm.CW_SHUTDOWN):   # zero torque applied, then disabled
                    self._send_rpdos(zero, cw)
                    if self._ctr_n:
                        self._ctr = self._ctr % self._ctr_n + 1
                        self._sync_msg.data[0] = self._ctr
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
        """Decode one received frame; returns the age (in SYNCs) of the data it carries, −1 if not a TPDO.

        Age by counting (CiA 301 transmission type 1: one frame per TPDO per SYNC, in order on the bus):
        the n-th frame of a TPDO answers the n-th SYNC, so a device answering later than the wait
        is one cycle old, not fresh. The count is anchored at open (one SYNC, answered by every
        TPDO, :meth:`_anchor`) and re-anchored at the newest SYNC after two whole SYNC intervals
        without a frame of that TPDO (a device that fell silent answers the SYNC it hears next; one
        answering within two periods never leaves two intervals empty). A device that skips exactly
        one answer is from then on counted one cycle old: wrong on the safe side.

        Age by the SYNC counter, for a TPDO that maps ``sync_counter`` (``[sync] counter`` = N set):
        the frame carries the counter c of the SYNC it answers; with c_now the last SYNC's counter,
        it answers SYNC ``syncs − (c_now − c) mod N`` (exact for frames less than N SYNCs old)."""
        hit = self._tpdo.get(msg.arbitration_id)
        if hit is None:
            ni = self._emcy_cob.get(msg.arbitration_id)
            if ni is not None:
                self._on_emcy(ni, msg.data)
            elif (ni := self._hb_cob.get(msg.arbitration_id)) is not None:
                self._on_heartbeat(ni, msg.data)
            return -1
        pdo, slots, k, ni = hit
        if len(msg.data) != pdo.size:
            if self._length_fault is None:
                self._length_fault = (
                    f"TPDO COB-ID 0x{msg.arbitration_id:03X} from node {self._node_names[ni]!r} has "
                    f"{len(msg.data)} data byte(s); the mapping expects {pdo.size} "
                    f"({', '.join(f'{e.signal} {e.type}' for e in pdo.entries)}): the device's PDO mapping differs "
                    f"from the mapping file (with configure_pdos = false the device keeps its own)")
            return -1
        pdo.decode_into(msg.data, self._vals, slots)
        self._received += 1
        cs = self._cslot[k]
        if cs >= 0:   # the device says which SYNC this answers: exact, whatever was skipped or late
            n = self._syncs - (self._ctr - int(self._vals[cs])) % self._ctr_n
            n = max(self._answers[k], min(n, self._syncs))
        else:
            n = self._syncs if self._quiet[k] >= 2 else min(self._answers[k] + 1, self._syncs)
        self._quiet[k] = 0
        self._seen[k] = True
        self._answers[k] = n
        return self._syncs - n

    def _on_emcy(self, ni: int, data) -> None:
        """An emergency frame of node ``ni``: queued as a session event; a fault one (any code but
        0x0000) is held as the node's fault until the node sends an error reset."""
        nd = self._map.nodes[ni]
        e = em.decode(data)
        self._emcy_count += 1
        who = f"{'amplifier' if nd.profile == 'cia402' else 'device'} {nd.name!r} (id {nd.node_id})"
        text = f"{who}: {e.text()}"
        if e.reset:
            self._emcy_fault.pop(ni, None)
        else:
            self._emcy_fault[ni] = text
        self.events.append({"kind": "emcy", "payload": {"node": nd.name, "node_id": nd.node_id, **e.as_dict(),
                                                         "text": text}})
        log.warning("canopen: %s", text)

    def _on_heartbeat(self, ni: int, data) -> None:
        """A heartbeat (CiA 301 §7.2.8.3.2): its time, and a fault while the node is not operational."""
        self._hb_last[ni] = time.monotonic()
        state = data[0] & 0x7F if len(data) else -1
        if state == 0x05:
            self._hb_fault.pop(ni, None)
        elif ni not in self._hb_fault:
            words = cb.NMT_STATES.get(state, "an unknown state")
            self._hb_fault[ni] = (f"{cb.who(self._map.nodes[ni])}: heartbeat says NMT {words} (0x{state & 0xFF:02X}): "
                                  "it left operational, no PDO is processed")

    def read(self) -> Measurement:
        import can

        bus, m = self._bus, self._m
        if bus is None:
            raise DriverError("canopen driver: read() before open()")
        while (msg := bus.recv(0.0)) is not None:   # frames that came after the last cycle's wait
            if self._take(msg) >= 0:
                self._late += 1
        seen, quiet = self._seen, self._quiet
        for k in range(len(seen)):
            quiet[k] = 0 if seen[k] else quiet[k] + 1
            seen[k] = False
        self._syncs += 1
        if self._ctr_n:
            self._ctr = self._ctr % self._ctr_n + 1
            self._sync_msg.data[0] = self._ctr
        try:
            bus.send(self._sync_msg)
        except can.CanError as exc:
            self._state, self._detail = "bus-off", f"SYNC not sent: {exc}"
            m.fresh = False
            m.age = self._syncs - min(self._answers) if self._answers else 0
            self._missed += 1
            return m
        answers, s = self._answers, self._syncs
        deadline = time.monotonic() + self._timeout
        while min(answers) < s:
            left = deadline - time.monotonic()
            # past the deadline, still take what has already arrived: this thread may have been
            # woken late, and frames waiting in the queue are this cycle's, not late ones
            msg = bus.recv(left if left > 0 else 0.0)
            if msg is None:
                break
            self._take(msg)
        m.t = time.monotonic()
        ages = self._node_age
        for ni in range(len(ages)):
            ages[ni] = 0
        for k, a in enumerate(answers):
            ni = self._tpdo_node[k]
            ages[ni] = max(ages[ni], s - a)
        age = max(ages) if ages else 0
        m.age = age
        m.fresh = age == 0
        if age:
            self._missed += 1
            if age >= 2:
                self._stale_cycles += 1
            for ni, a in enumerate(ages):
                self._node_missed[ni] = self._node_missed[ni] + 1 if a else 0
            self._state = "stale"
        else:
            for ni in range(len(self._node_missed)):
                self._node_missed[ni] = 0
            self._state = "open"
        m.fault = self._length_fault
        for ni, name, sl in self._status_slots:
            if sl < 0:
                continue
            sw = int(self._vals[sl])
            st = cm.statusword_state(sw)
            if st == "fault":
                m.fault = f"amplifier {name!r} reports the CiA 402 fault state (statusword 0x{sw:04X})"
                self._state = "fault"
                self._left.setdefault(ni, st)
            elif st != "operation enabled":   # STO lost, quick stop, disabled by its own input: no torque follows
                m.fault = (f"amplifier {name!r} left operation enabled: it is {st!r} (statusword 0x{sw:04X}); "
                           "the command is stopped")
                self._state = "fault"
                self._left.setdefault(ni, st)
            elif ni in self._left:
                m.fault = (f"amplifier {name!r} left operation enabled in this run ({self._left[ni]!r}); it is not "
                           "re-enabled before the next start")
                self._state = "fault"
        if self._emcy_fault:
            emcy = "; ".join(self._emcy_fault.values())
            m.fault = emcy if m.fault is None else f"{m.fault}; {emcy}"
        if self._hb_cob:
            for ni, last in enumerate(self._hb_last):
                if m.t - last > self._hb_timeout and ni not in self._hb_fault:
                    self._hb_fault[ni] = (f"{cb.who(self._map.nodes[ni])}: no heartbeat for {m.t - last:.3g} s "
                                          f"(producer time 0x1017 = {self.options.heartbeat_ms} ms)")
            if self._hb_fault:
                hb = "; ".join(self._hb_fault.values())
                m.fault = hb if m.fault is None else f"{m.fault}; {hb}"
        if m.fault is not None and self._state != "fault":
            self._state = "fault"
        return m

    def write(self, command: Command) -> None:
        import can

        if self._bus is None:
            raise DriverError("canopen driver: write() before open()")
        try:   # a drive reporting anything but operation enabled is never sent a non-zero torque
            self._send_rpdos(command.u if self._state != "fault" else self._zero_u, cm.CW_ENABLE_OPERATION)
        except can.CanError as exc:
            self._state, self._detail = "bus-off", f"RPDO not sent: {exc}"

    # ---- faults: outside the cycle
    def fault_report(self) -> str:
        """Each amplifier in the fault state (statusword) or that sent a fault EMCY: its error code
        0x603F, read by SDO (expedited upload on the raw bus: the loop has stopped sending SYNCs)."""
        if self._bus is None or not hasattr(self, "_status_slots"):
            return ""
        faulted = {ni for ni in self._emcy_fault}
        for ni, nd in enumerate(self._map.nodes):
            sl = self._aux.get(f"{nd.name}.statusword", -1)
            if nd.profile == "cia402" and sl >= 0 and \
                    cm.statusword_state(int(self._vals[sl])) in ("fault", "fault reaction active"):
                faulted.add(ni)
        out = []
        for ni in sorted(faulted):
            nd = self._map.nodes[ni]
            if nd.profile != "cia402":
                continue
            try:
                code = struct.unpack_from("<H", self._sdo_upload(nd.node_id, 0x603F, 0).ljust(2, b"\0"))[0]
            except DriverError as exc:
                out.append(f"amplifier {nd.name!r}: {exc}")
                continue
            out.append(f"amplifier {nd.name!r} (id {nd.node_id}) error code 0x603F = 0x{code:04X} "
                       f"({em.describe(code)}); reset the fault before the next start")
            self.events.append({"kind": "fault", "payload": {"node": nd.name, "node_id": nd.node_id, "code": code,
                                                              "code_hex": f"0x{code:04X}", "words": em.describe(code),
                                                              "text": out[-1]}})
        return "; ".join(out)

    def reset_faults(self, node: str | None = None, timeout_s: float = 2.0) -> list[dict[str, Any]]:
        """Fault reset of every amplifier, or of ``node``, with the driver closed: opens the bus,
        runs :func:`drivers.canopen_faults.reset_faults` on it, closes it. Raises
        :class:`plant.errors.InputError` for an unknown ``node``, DriverError when a device does
        not answer."""
        if self.is_open:
            raise DriverError("canopen: reset_faults() needs the driver closed (the loop owns an open one)")
        m = cm.load_map(self.options.map_file, self.rig.kind, self._n_gauges(self.rig))
        amps = [nd for nd in m.nodes if nd.profile == "cia402"]
        if node is not None:
            amps = [nd for nd in amps if nd.name == node]
            if not amps:
                raise InputError(f"node = {node!r}: not an amplifier of the {self.rig.kind} mapping; amplifiers: "
                                 f"{', '.join(nd.name for nd in m.nodes if nd.profile == 'cia402')}")
        self._open_bus()
        try:
            return cf.reset_faults(self._bus, amps, self.options.sdo_timeout_s, timeout_s)
        finally:
            self._shutdown_bus(None)

    def _sdo_upload(self, node_id: int, index: int, sub: int) -> bytes:
        return cf.sdo_upload(self._bus, node_id, index, sub, self.options.sdo_timeout_s, self._take)

    def health(self) -> Health:
        if self._bus is None:
            return Health(False, "closed")
        silent = [nd.name for nd, k in zip(self._map.nodes, self._node_missed) if k]
        detail = self._detail or (f"silent for the last SYNC(s): {', '.join(silent)}" if silent else "")
        counters: dict[str, Any] = {"syncs": self._syncs, "missed": self._missed, "stale": self._stale_cycles,
                                    "late_frames": self._late, "emcy": self._emcy_count}
        counters.update({f"{nd.name}_missed_in_row": k for nd, k in zip(self._map.nodes, self._node_missed)})
        return Health(self._state == "open", self._state, detail, counters)

    def aux(self, signal: str) -> float:
        """Last value of a mapped signal outside y (``"motor_velocity"``, ``"amplifier.statusword"``)."""
        try:
            return float(self._vals[self._aux[signal]])
        except KeyError:
            raise InputError(f"signal {signal!r} is not mapped; mapped: {', '.join(self._aux)}") from None
