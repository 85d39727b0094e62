"""The loop process: spawned, real-time where the OS allows, and fail-safe.

The web process talks to it through two pipes and one shared-memory ring::

    web ──cmd pipe──▶ loop      LoopSpec once, then SetReference / SetController / Stop
    web ◀─event pipe── loop     ("started" | "applied" | "refused" | "stopped" | "failed", payload)
    web ◀──TickRing─── loop     one float64 row per cycle + counters (server.ring)

Inside the loop process the main thread runs :class:`server.loop.LoopRunner`;
a receiver thread unpickles commands and queues them for the runner (applied
between two cycles); a sender thread forwards the runner's events and
publishes its counters to the ring header, so the loop never waits on a pipe.

Fail-safe: when the web process dies, its end of the command pipe closes; the
receiver sees EOF and stops the runner with reason ``web-process-died`` (zero
torque, driver closed). SIGTERM stops it the same way; SIGINT (Ctrl-C in the
terminal reaches the whole process group) is ignored: the web process decides.

Processes are started with ``spawn`` and kept one *warm*: a spare process has
already imported numpy, the plant and the drivers when an experiment starts.
"""

from __future__ import annotations

import collections
import copy
import copyreg
import ctypes
import gc
import logging
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import types
from dataclasses import dataclass, field
from typing import Any

from server.settings import LoopSettings

log = logging.getLogger(__name__)

POLICIES = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR"}


def _mappingproxy(d: dict) -> types.MappingProxyType:
    return types.MappingProxyType(d)


def _pickle_mappingproxy(m: types.MappingProxyType):
    return _mappingproxy, (dict(m),)


# Rigs keep their extra TOML keys in read-only mappingproxies; controllers hold
# their rig, and are pickled to the loop process (at start and on gains changes).
copyreg.pickle(types.MappingProxyType, _pickle_mappingproxy)


@dataclass(frozen=True)
class LoopSpec:
    """Everything a loop process needs to run one experiment (pickled once)."""

    experiment_id: str
    rig_toml: str
    driver: str
    driver_options: dict
    controller: Any
    ring_name: str
    loop: LoopSettings = field(default_factory=LoopSettings)
    setpoint: list | None = None


def set_realtime(settings: LoopSettings) -> dict[str, Any]:
    """Ask for SCHED_FIFO (else the best available) and lock memory; say what was granted."""
    info: dict[str, Any] = {"policy": "SCHED_OTHER", "priority": 0, "nice": 0, "realtime": False,
                            "cpu": None, "memory_locked": False, "warning": None}
    if settings.cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.cpu})
            info["cpu"] = settings.cpu
        except OSError as exc:
            info["warning"] = f"could not pin the loop to CPU {settings.cpu}: {exc}"
    refused = "real-time scheduling disabled by the settings (loop.realtime = false)"
    if settings.realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
            info.update(policy="SCHED_FIFO", priority=settings.priority, realtime=True)
        except (OSError, AttributeError) as exc:
            refused = f"SCHED_FIFO refused ({exc})"
    if not info["realtime"]:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
            info["nice"] = -10
        except OSError:
            pass
        info["warning"] = (f"the control loop is not real-time: {refused}; it runs as "
                           f"SCHED_OTHER nice {info['nice']} and periods may stretch by milliseconds under load. "
                           "Run the server with CAP_SYS_NICE (or an rtprio limit in /etc/security/limits.conf).")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        info["memory_locked"] = libc.mlockall(3) == 0   # MCL_CURRENT | MCL_FUTURE
    except (OSError, AttributeError):
        pass
    return info


def loop_main(cmd_conn, evt_conn) -> None:
    """Entry point of a (warm) loop process: wait for a LoopSpec, run it, exit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import importlib

    for mod in ("numpy", "drivers.registry", "drivers.sim", "drivers.canopen", "plant.simulate", "server.loop"):
        importlib.import_module(mod)   # warm, before the spec arrives
    warm_controllers()
    _warm_kernels()
    try:
        evt_conn.send(("warm", {"pid": os.getpid()}))   # LoopProcess.ready() waits for this
        spec = cmd_conn.recv()
    except (EOFError, OSError):
        return
    if spec is None:
        return
    _run(spec, cmd_conn, evt_conn)


def warm_controllers() -> None:
    """Import the controllers package's modules, so unpickling the spec's controller is quick."""
    import importlib
    import pkgutil

    try:
        pkg = importlib.import_module("controllers")
        for m in pkgutil.iter_modules(pkg.__path__):
            if m.name != "cli":
                importlib.import_module(f"controllers.{m.name}")
    except Exception:   # best effort: unpickling imports what it needs anyway
        pass


def _warm_kernels() -> None:
    """Load the plant's compiled kernels (numba cache) while the process waits for work."""
    from plant.rig import builtin_rig_names, load_rig
    from plant.simulate import Stepper

    for name in builtin_rig_names():
        try:
            st = Stepper(load_rig(name))
            st.measure()
            st.apply(0.0 if st.rig.kind == "flexible_arm" else [0.0, 0.0, 0.0])
        except Exception:   # best effort: the experiment will compile what it needs
            pass


def _run(spec: LoopSpec, cmd_conn, evt_conn) -> None:
    import numpy as np

    from drivers.base import n_outputs
    from drivers.registry import make_driver
    from plant.rig import loads_rig
    from server import ring as rb
    from server.loop import LoopRunner, MonotonicClock

    ring = rb.TickRing.attach(spec.ring_name)
    ring.ints[rb.I_PID] = os.getpid()
    outbox: collections.deque = collections.deque()
    wake = threading.Event()
    state = {"web_dead": False, "done": False}

    def notify(kind: str, payload: dict) -> None:
        outbox.append((kind, payload))
        wake.set()

    def send(msg) -> None:
        try:
            evt_conn.send(msg)
        except (OSError, ValueError):
            state["web_dead"] = True

    sched = set_realtime(spec.loop)
    ring.ints[rb.I_POLICY] = {"SCHED_OTHER": 0, "SCHED_FIFO": 1}.get(sched["policy"], 0)
    ring.ints[rb.I_PRIORITY] = sched["priority"]
    sys.setswitchinterval(0.0005)   # the loop thread gets the GIL back quickly from helper threads
    try:
        rig = loads_rig(spec.rig_toml)
        driver = make_driver(spec.driver, rig, spec.driver_options)
        driver.open()
    except Exception as exc:
        ring.ints[rb.I_STATE] = rb.STATES.index("failed")
        send(("failed", {"error": f"{type(exc).__name__}: {exc}", "scheduler": sched}))
        ring.close()
        return

    runner = LoopRunner(driver, spec.controller, rig.sampling.period, MonotonicClock(spec.loop.spin_us * 1e-6),
                        rig=rig, ring=ring, setpoint=None if spec.setpoint is None else np.asarray(spec.setpoint),
                        watchdog_cycles=spec.loop.watchdog_for(rig.sampling.period), limit_margin=spec.loop.limit_margin,
                        notify=notify)
    try:   # compile/warm the controller's step on a throw-away copy
        copy.deepcopy(spec.controller).step(np.zeros(n_outputs(rig)), np.zeros_like(runner._ref))
    except Exception:
        pass

    def receiver() -> None:
        while True:
            try:
                obj = cmd_conn.recv()
            except (EOFError, OSError):
                state["web_dead"] = True
                runner.request_stop("web-process-died", "the web process closed the command pipe")
                return
            except Exception as exc:   # an unpicklable command: report, keep running
                notify("refused", {"kind": "command", "error": f"{type(exc).__name__}: {exc}"})
                continue
            if obj is None:
                return
            runner.submit(obj)

    def publish() -> None:
        ints = ring.ints
        ints[rb.I_CYCLES], ints[rb.I_OVERRUNS] = runner.cycles, runner.overruns
        ints[rb.I_STALE], ints[rb.I_LATE_1MS] = runner.stale, runner.late_1ms
        ints[rb.I_HEARTBEAT] += 1
        if runner.t0 == runner.t0:
            ring.floats[rb.F_T0] = runner.t0

    def sender() -> None:
        while True:
            wake.wait(0.05)
            wake.clear()
            publish()
            while outbox:
                send(outbox.popleft())
            if state["done"] and not outbox:
                return

    signal.signal(signal.SIGTERM, lambda *_: runner.request_stop("stopped", "loop process terminated (SIGTERM)"))
    threading.Thread(target=receiver, name="loop-commands", daemon=True).start()
    snd = threading.Thread(target=sender, name="loop-events", daemon=True)
    snd.start()
    ring.floats[rb.F_PERIOD] = rig.sampling.period
    ring.ints[rb.I_STATE] = rb.STATES.index("running")
    notify("started", {"scheduler": sched, "pid": os.getpid(), "t0_monotonic": time.monotonic()})
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        runner.run()
    except Exception as exc:   # a driver or ring failure: zero torque, then report
        try:
            runner._cmd.u[:] = 0.0
            driver.write(runner._cmd)
        except Exception:
            pass
        if not runner.stopped:
            notify("stopped", {"reason": "error", "detail": f"loop failed: {type(exc).__name__}: {exc}",
                               "t": None, "cycle": runner.cycles})
    finally:
        gc.enable()
        try:
            driver.close()
        except Exception as exc:
            notify("refused", {"kind": "close", "error": f"driver close failed: {exc}"})
        publish()
        ring.ints[rb.I_STATE] = rb.STATES.index("stopped")
        ring.ints[rb.I_REASON] = rb_reason(runner.stop_reason)
        state["done"] = True
        wake.set()
        snd.join(2.0)
        if state["web_dead"]:
            ring.unlink()   # its owner is gone
        ring.close()


def rb_reason(reason: str | None) -> int:
    from server.loop import STOP_REASONS

    return STOP_REASONS.index(reason) if reason in STOP_REASONS else STOP_REASONS.index("error")


# --------------------------------------------------------------------------- web side
class LoopProcess:
    """The web side of one loop process (spawned at once, waiting for its spec)."""

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        cmd_r, self.cmd = ctx.Pipe(duplex=False)
        self.events, evt_w = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=loop_main, args=(cmd_r, evt_w), name="armlab-loop", daemon=True)
        self.proc.start()
        cmd_r.close()
        evt_w.close()
        self._lock = threading.Lock()
        self._warm = False

    def send(self, obj: Any) -> None:
        """Send a spec or command; raises ``BrokenPipeError`` if the process is gone."""
        with self._lock:
            self.cmd.send(obj)

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def ready(self, timeout: float) -> bool:
        """Wait until the process has imported and warmed everything (its first event).

        True when it is warm, False when it is still warming after ``timeout`` s (it
        then takes its spec when it gets there: the manager's start timeout covers
        that); raises ``RuntimeError`` if the process exits meanwhile."""
        if self._warm:
            return True
        if not self.events.poll(timeout):
            return False
        try:
            kind, _ = self.events.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"the loop process exited while warming up (exit code {self.proc.exitcode})") from None
        if kind != "warm":
            raise RuntimeError(f"the loop process sent {kind!r} before it was warm")
        self._warm = True
        return True

    def close(self, timeout: float = 5.0) -> None:
        """Let the process exit (it stops its experiment on EOF), then reap it."""
        try:
            self.cmd.close()
        except OSError:
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
        self.events.close()


class LoopPool:
    """Keeps one spawned loop process warm, so starting an experiment is quick.

    The spare taken by an experiment is replaced once no experiment runs (:meth:`refill`), never
    beside a running loop: a spare's start-up (imports, compiled kernels: seconds of CPU on both
    cores) beside a running loop held a CAN device's answers back for several SYNCs in a row on a
    2-vCPU machine. :meth:`take` waits for a spare that is still warming instead of spawning a
    second process beside it.
    """

    def __init__(self, warm: bool = True, take_wait_s: float = 60.0):
        self._warm = warm
        self._take_wait_s = take_wait_s
        self._spare: LoopProcess | None = None
        self._warming: threading.Event | None = None   # set when the spawn under way has finished
        self._lock = threading.Lock()
        self._closed = False
        if warm:
            self._refill()

    def _refill(self) -> None:
        with self._lock:
            if self._closed or self._spare is not None or self._warming is not None:
                return
            done = self._warming = threading.Event()

        def spawn() -> None:
            try:
                p = LoopProcess()
                p.ready(max(300.0, self._take_wait_s))   # a cold numba cache on a loaded machine: minutes
            except Exception:   # the next take() spawns its own process and reports what fails
                if not (self._closed or sys.is_finalizing()):   # at exit the spare dies with its parent
                    log.exception("warming a spare loop process failed")
                p = None
            with self._lock:
                keep = p is not None and not self._closed and self._spare is None
                if keep:
                    self._spare = p
                self._warming = None
            done.set()
            if p is not None and not keep:
                p.close()

        threading.Thread(target=spawn, name="loop-spawner", daemon=True).start()

    def take(self) -> LoopProcess:
        """A loop process waiting for its spec: the spare, the one still warming, or a new one."""
        with self._lock:
            warming = self._warming if self._spare is None else None
        if warming is not None:
            warming.wait(self._take_wait_s)
        with self._lock:
            p, self._spare = self._spare, None
        if p is None or not p.alive:
            if p is not None:
                p.close(0.1)
            p = LoopProcess()
            try:
                p.ready(self._take_wait_s)
            except RuntimeError:
                p.close(0.1)
                raise
        return p

    def refill(self) -> None:
        """Warm the next spare; the manager calls it when no experiment runs."""
        if self._warm:
            self._refill()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            p, self._spare = self._spare, None
        if p is not None:
            p.close()
