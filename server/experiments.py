"""Experiments in the web process: validate, start a loop process, relay commands, end.

An :class:`Experiment` is one run of one controller on one rig through one
driver. The :class:`ExperimentManager` validates a request completely before
anything starts (rig, driver and its options, controller and gains: a bad
value is a 422 and no process is touched), then hands a :class:`LoopSpec` to a
warm loop process and follows it through its event pipe.

Per experiment, the *tick consumers* (the WebSocket hub, the session
recorder, the model monitor, the 3D view …) read the tick ring: objects with
``on_rows(rows, first_seq, dropped)``, ``on_event(t, kind, payload)`` and
``on_end(reason, detail)``. Factories in ``ExperimentManager.consumer_factories``
are called (in a worker thread: a recorder opens its session in the database)
for each new experiment; that is the seam where sessions and the 3D view plug in.

Two ways to be fed:

* a consumer with ``threaded = True`` (the recorder, the model monitor) gets a
  thread of its own with its own :class:`server.ring.RingReader`
  (:class:`RingDrain`): what it does never delays the event loop, and a stalled
  event loop or a slow viewer never delays it (the ring holds
  ``loop.ring_seconds`` of ticks for it). Its ``on_rows``, the final
  ``stopped`` event and ``on_end`` all come from that thread; other events
  (setpoint, gains, a device's ``emcy``) come from the event loop, so its ``on_event`` must be
  thread-safe;
* any other consumer (the WebSocket hub, whose queues belong to the event
  loop) is fed by a pump task on the event loop every ``stream.interval_ms``.

Nothing CPU-bound or blocking runs on the event loop: validation, controller
design, rig-version files, the loop process hand-over and the consumers'
set-up go to worker threads (``asyncio.to_thread``).

The E-stop (:meth:`ExperimentManager.estop_now`) sets the flag in every running
experiment's ring synchronously, from whichever thread asks (the dedicated
E-stop server's, or a route before its first ``await``); the latch and the
bookkeeping follow on the event loop.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import uuid
from datetime import datetime, timezone
from typing import Any, Callable

import numpy as np

from drivers import telemetry
from drivers.registry import check_driver
from plant.errors import InputError
from plant.rig import Rig
from server import ring as rb
from server.loop import STOP_REASONS, SetController, SetReference, Stop
from server.process import LoopPool, LoopProcess, LoopSpec
from server.settings import Settings
from server.setpoints import LEAD, ScheduleReference, plan

log = logging.getLogger(__name__)


class Conflict(Exception):
    """The request is valid but the server's state refuses it (HTTP 409)."""


class NotFound(KeyError):
    def __str__(self) -> str:
        return f"no experiment {self.args[0]!r}"


class DeviceError(Exception):
    """The driver could not be opened or the loop process failed to start (HTTP 503)."""


def jsonable(o: Any) -> Any:
    """numpy arrays/scalars → lists/floats, non-finite floats → None."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, np.generic):
        return jsonable(o.item())
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def json_response(o: Any, status_code: int = 200) -> Any:
    """``o`` as a rendered JSON response (non-finite floats → null), built in the calling thread.

    A sync route runs in a worker thread, but FastAPI encodes the dict it returns
    (``jsonable_encoder``, then ``json.dumps``) on the event loop: for a big
    result (an analysis, its curves, thousands of samples) that is tens to
    hundreds of milliseconds during which nothing else is served. Returning
    this instead keeps the encoding in the worker thread; the route keeps its
    return annotation for the OpenAPI schema.
    """
    import json

    from fastapi.responses import Response

    body = json.dumps(jsonable(o), separators=(",", ":"), allow_nan=False).encode()
    return Response(body, status_code=status_code, media_type="application/json")


def check_finite(o: Any, path: str) -> None:
    """Raise InputError naming the first NaN/inf (or non-number leaf) in a gains/weights tree."""
    if isinstance(o, dict):
        for k, v in o.items():
            check_finite(v, f"{path}.{k}")
    elif isinstance(o, (list, tuple)):
        for i, v in enumerate(o):
            check_finite(v, f"{path}[{i}]")
    elif isinstance(o, bool) or not isinstance(o, (int, float)):
        if not isinstance(o, str):
            raise InputError(f"{path} = {o!r}: must be a number or a list of numbers")
    elif not math.isfinite(o):
        raise InputError(f"{path} = {o!r}: must be a finite number (no NaN or infinity)")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class Experiment:
    """One running (or finished) experiment, as the web process sees it."""

    def __init__(self, exp_id: str, rig_name: str, rig: Rig, rig_source: str, driver: str,
                 driver_options: dict, controller_name: str, controller: Any, user: str):
        self.id, self.rig_name, self.rig, self.rig_source = exp_id, rig_name, rig, rig_source
        self.kind = rig.kind
        self.driver, self.driver_options = driver, driver_options
        self.controller_name, self.controller = controller_name, controller
        self.user = user
        self.state = "starting"
        self.end_reason: str | None = None
        self.end_detail = ""
        self.started_at = _now()
        self.ended_at: str | None = None
        self.scheduler: dict[str, Any] = {}
        self.setpoint: dict[str, Any] | None = None
        self.schedule: Any = None     # the last setpoint's plan (controllers.trajectories.Schedule)
        self.warnings: list[str] = []
        self.events: list[dict[str, Any]] = []
        self.session_id: str | None = None
        self.consumers: list[Any] = []
        self.drains: list[RingDrain] = []
        self.ring: rb.TickRing | None = None
        self.proc: LoopProcess | None = None
        self.channels = telemetry.names(rig.kind)
        self.rate_hz = rig.sampling.rate
        self._started: asyncio.Future | None = None
        self._ended = asyncio.Event()
        self._attached = asyncio.Event()   # consumers attached (or never will be): the end may proceed
        self._pump: asyncio.Task | None = None

    @property
    def running(self) -> bool:
        return self.state in ("starting", "running")

    def send(self, command: Any) -> None:
        """Queue a command for the loop (applied between two cycles)."""
        if self.proc is None:
            raise Conflict(f"experiment {self.id} has no loop process")
        try:
            self.proc.send(command)
        except (BrokenPipeError, OSError) as exc:
            raise Conflict(f"experiment {self.id}: the loop process is gone ({exc})") from None

    def loop_stats(self) -> dict[str, Any]:
        """Rate, period error and counters from the ring (the last ≤ 5 s of ticks)."""
        r = self.ring
        out: dict[str, Any] = {"rate_hz": None, "period_error_p99_us": None, "period_error_p50_us": None,
                               "lateness_p99_us": None, "overruns": None, "cycles": None, "stale_cycles": None,
                               "late_over_1ms": None, "nominal_rate_hz": self.rate_hz,
                               "scheduler": self.scheduler.get("policy"), "realtime": self.scheduler.get("realtime"),
                               "warning": self.scheduler.get("warning")}
        if r is None or r.ints is None:
            return out
        ints = r.ints
        out.update(cycles=int(ints[rb.I_CYCLES]), overruns=int(ints[rb.I_OVERRUNS]),
                   stale_cycles=int(ints[rb.I_STALE]), late_over_1ms=int(ints[rb.I_LATE_1MS]))
        rows = r.latest(int(5 * self.rate_hz))
        if len(rows) >= 3:
            period = rows[1:, 2]
            err = np.abs(period - 1.0 / self.rate_hz) * 1e6
            span = rows[-1, 0] - rows[0, 0]
            out.update(rate_hz=float((len(rows) - 1) / span) if span > 0 else None,
                       period_error_p99_us=float(np.percentile(err, 99)),
                       period_error_p50_us=float(np.percentile(err, 50)),
                       lateness_p99_us=float(np.percentile(rows[:, 3], 99) * 1e6))
        return out

    def summary(self) -> dict[str, Any]:
        return {"id": self.id, "rig": self.rig_name, "kind": self.kind, "driver": self.driver,
                "driver_options": self.driver_options, "controller": self.controller_name, "state": self.state,
                "end_reason": self.end_reason, "end_detail": self.end_detail, "started_at": self.started_at,
                "ended_at": self.ended_at, "user": self.user, "setpoint": self.setpoint,
                "session_id": self.session_id, "rate_hz": self.rate_hz, "channels": self.channels}


class ExperimentManager:
    """Starts, commands and ends experiments (see the module docstring)."""

    def __init__(self, settings: Settings, rigs: dict[str, tuple[Rig, str]], controllers: Any,
                 consumer_factories: list[Callable[[Experiment], Any]] | None = None, warm: bool = True):
        self.settings = settings
        self.rigs = rigs
        self.controllers = controllers
        self.consumer_factories = list(consumer_factories or [])
        self.experiments: dict[str, Experiment] = {}
        self.estop: dict[str, Any] = {"latched": False, "since": None, "by": None, "stopped": []}
        self._pool = LoopPool(warm=warm)
        self._closing = False
        self._tasks: set[asyncio.Task] = set()   # keep references: the loop holds tasks only weakly
        self._estop_requested = False   # set by estop_now (any thread), cleared by reset_estop
        # the E-stop endpoint's process (server.routes.estop.EstopServer): told of every ring, it flags them itself
        self.estop_hooks: Any = None
        self.resetting: set[str] = set()   # rigs whose drives a fault reset has open (routes/drivers.py)
        self.estop_requests = 0

    def _spawn(self, coro) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ---- lookup
    def get(self, exp_id: str) -> Experiment:
        exp = self.experiments.get(exp_id)
        if exp is None:
            raise NotFound(exp_id)
        return exp

    def running(self) -> list[Experiment]:
        return [e for e in self.experiments.values() if e.running]

    def controller_names(self, kind: str) -> list[str]:
        return list(self.controllers.controller_names(kind))

    def rig(self, name: str) -> tuple[Rig, str]:
        """The rig to run: the version accepted through /api/rig-versions if there is one, else as loaded.

        Sessions store the rig file as run (and its digest), so accepting a
        correction changes what new experiments use, never what old ones were.
        """
        hit = self.rigs.get(name)
        if hit is None:
            raise InputError(f"rig = {name!r}: unknown rig; known: {', '.join(sorted(self.rigs))}")
        from analysis.identify.versions import RigVersions

        current = RigVersions(self.settings.data_dir / "rigs").current(name)
        if current is not None:
            rig, meta = current
            return rig, f"accepted version {str(meta.get('digest', ''))[:12]} of {hit[1]}"
        return hit

    def hub_inertias(self, rig: Rig) -> list[float]:
        """The hub inertias (kg m²) the rig has been: this one's, and the lightest and heaviest of its
        stored versions (``/api/rig-versions``); the design guard checks gains on each."""
        out = {float(rig.hub.inertia)} if hasattr(rig, "hub") else set()
        if not out:
            return []
        from analysis.identify.versions import RigVersions

        versions = RigVersions(self.settings.data_dir / "rigs")
        seen = []
        try:
            for meta in versions.list(rig.name):
                v, _ = versions.get(rig.name, meta["digest"])
                seen.append(float(v.hub.inertia))
        except (InputError, OSError, KeyError, AttributeError):   # no versions, or not readable: the rig alone
            pass
        if seen:
            out |= {min(seen), max(seen)}
        return sorted(out)

    # ---- start
    async def start(self, body: dict[str, Any], user: str) -> Experiment:
        if self.estop["latched"]:
            raise Conflict("the E-stop is latched: reset it (POST /api/estop/reset) before starting")
        rig, source = await asyncio.to_thread(self.rig, body["rig"])   # reads rig-version files
        if rig.kind == "flexible_arm" and len(rig.gauges.positions) != 3:
            raise InputError(f"rig = {body['rig']!r}: has {len(rig.gauges.positions)} strain gauges; "
                             "the telemetry layout carries exactly 3")
        for k in ("gains", "weights"):
            if body.get(k) is not None:
                check_finite(body[k], k)
        names = self.controller_names(rig.kind)
        if body["controller"] not in names:
            raise InputError(f"controller = {body['controller']!r}: unknown for a {rig.kind} rig; "
                             f"known: {', '.join(names)}")
        opts = await asyncio.to_thread(check_driver, body["driver"], rig, body.get("driver_options") or {})
        ctl = await asyncio.to_thread(self.controllers.make_controller, body["controller"], rig,
                                      gains=body.get("gains"), weights=body.get("weights"))
        running = self.running()
        if len(running) >= self.settings.loop.max_experiments:
            raise Conflict(f"{len(running)} experiments are running (loop.max_experiments = "
                           f"{self.settings.loop.max_experiments}); stop one first")
        if any(e.rig_name == body["rig"] for e in running):
            raise Conflict(f"rig {body['rig']!r} is already running an experiment")
        if body["rig"] in self.resetting:
            raise Conflict(f"rig {body['rig']!r}: a fault reset is under way; start again when it has answered")

        if self.estop["latched"] or self._estop_flagged():   # an E-stop came in while the request was checked
            raise Conflict("the E-stop is latched: reset it (POST /api/estop/reset) before starting")

        exp = Experiment(uuid.uuid4().hex[:12], body["rig"], rig, source, body["driver"],
                         opts.model_dump(mode="json"), body["controller"], ctl, user)
        n_cols = len(exp.channels)
        # synchronous (no await between the checks above and registering the experiment: two starts on one
        # rig must not both pass); cheap: the segment's pages are the kernel's zero pages until written
        exp.ring = rb.TickRing.create(n_cols, max(1024, int(self.settings.loop.ring_seconds * exp.rate_hz)))
        loop = asyncio.get_running_loop()
        exp._started = loop.create_future()
        self.experiments[exp.id] = exp
        if self.estop_hooks is not None:   # before the check below: the endpoint reads the pipe when it fires
            self.estop_hooks.add_ring(exp.id, exp.ring.name)
        if self._estop_flagged():   # an E-stop fired (here or in the endpoint) before it could see this ring
            exp.ring.request_estop()
        try:
            exp.proc = await asyncio.to_thread(self._hand_over, exp, rig, ctl)
        except Exception as exc:
            exp._attached.set()
            self._discard(exp)
            raise DeviceError(f"could not start the loop process: {exc}") from exc
        loop.add_reader(exp.proc.events.fileno(), self._on_readable, exp)
        try:
            await asyncio.wait_for(asyncio.shield(exp._started), self.settings.loop.start_timeout_s)
        except asyncio.TimeoutError:
            exp._attached.set()
            await self._finish(exp, "error", "the loop process did not start in time")
            raise DeviceError(f"experiment {exp.id}: the loop process did not start within "
                              f"{self.settings.loop.start_timeout_s:g} s") from None
        except DeviceError:
            exp._attached.set()
            raise
        consumers = await asyncio.to_thread(self._make_consumers, exp)
        exp.consumers.extend(consumers)
        for c in consumers:
            if getattr(c, "threaded", False):
                drain = RingDrain(exp, c, self._drain_warning)
                exp.drains.append(drain)
                drain.start()
        exp._pump = asyncio.create_task(self._pump_ticks(exp), name=f"pump-{exp.id}")
        exp._attached.set()
        return exp

    def _hand_over(self, exp: Experiment, rig: Rig, ctl: Any) -> LoopProcess:
        """Take a warm loop process and send it the spec (pickling the controller: a worker thread's job)."""
        from plant.rig import dumps_rig

        proc = self._pool.take()
        proc.send(LoopSpec(exp.id, dumps_rig(rig), exp.driver, exp.driver_options, ctl, exp.ring.name,
                           self.settings.loop))
        return proc

    def _make_consumers(self, exp: Experiment) -> list[Any]:
        """Call every consumer factory (in a worker thread: a recorder opens its session in the database)."""
        out = []
        for factory in self.consumer_factories:
            try:
                c = factory(exp)
            except Exception as exc:   # the experiment runs on; the failure is shown in /api/status
                log.exception("tick consumer factory %r failed for experiment %s", factory, exp.id)
                exp.warnings.append(f"{getattr(factory, '__name__', type(factory).__name__)} failed: "
                                    f"{type(exc).__name__}: {exc} (e.g. this experiment is not recorded)")
                continue
            if c is not None:
                out.append(c)
        return out

    @staticmethod
    def _drain_warning(exp: Experiment, consumer: Any, method: str, exc: Exception) -> None:
        exp.warnings.append(f"{type(consumer).__name__}.{method} failed: {type(exc).__name__}: {exc}; removed")

    def _discard(self, exp: Experiment) -> None:
        self.experiments.pop(exp.id, None)
        if self.estop_hooks is not None:
            self.estop_hooks.remove_ring(exp.id)
        if exp.ring is not None:
            exp.ring.close()
            exp.ring.unlink()
            exp.ring = None

    # ---- events from the loop process
    def _on_readable(self, exp: Experiment) -> None:
        conn = exp.proc.events
        try:
            while conn.poll():
                kind, payload = conn.recv()
                self._handle(exp, kind, payload)
        except (EOFError, OSError):
            asyncio.get_running_loop().remove_reader(conn.fileno())
            if exp.running:
                code = exp.proc.proc.exitcode
                self._spawn(self._finish(exp, "error", f"the loop process exited unexpectedly (exit code {code})"))

    def _handle(self, exp: Experiment, kind: str, payload: dict) -> None:
        if kind == "started":
            exp.state = "running"
            exp.scheduler = payload.get("scheduler", {})
            if exp.scheduler.get("warning"):
                log.warning("experiment %s: %s", exp.id, exp.scheduler["warning"])
            if exp._started and not exp._started.done():
                exp._started.set_result(True)
        elif kind == "failed":
            exp.scheduler = payload.get("scheduler", {})
            err = payload.get("error", "driver failed to open")
            if exp._started and not exp._started.done():
                exp._started.set_exception(DeviceError(f"driver {exp.driver!r} could not open: {err}"))
            self._spawn(self._finish(exp, "error", err, failed=True))
        elif kind in ("applied", "refused"):
            ev = {"kind": payload.get("kind"), "t": payload.get("t"), "cycle": payload.get("cycle"),
                  "applied": kind == "applied", "payload": payload.get("payload"), "error": payload.get("error")}
            exp.events.append(ev)
            del exp.events[:-200]
            for c in list(exp.consumers):
                self._call(exp, c, "on_event", ev["t"], ev["kind"] if kind == "applied" else f"{ev['kind']}-refused",
                           ev["payload"] if kind == "applied" else {"error": ev["error"]})
        elif kind == "device":   # a device's own report (a CANopen EMCY): kept, logged, shown
            ev = {"kind": payload.get("kind"), "t": payload.get("t"), "cycle": payload.get("cycle"),
                  "applied": None, "payload": payload.get("payload"), "error": None}
            exp.events.append(ev)
            del exp.events[:-200]
            text = (ev["payload"] or {}).get("text") if isinstance(ev["payload"], dict) else None
            log.warning("experiment %s: %s %s", exp.id, ev["kind"], text or ev["payload"])
            for c in list(exp.consumers):
                self._call(exp, c, "on_event", ev["t"], ev["kind"], ev["payload"])
        elif kind == "stopped":
            self._spawn(self._finish(exp, payload.get("reason", "stopped"), payload.get("detail", ""),
                                     t=payload.get("t")))

    def _call(self, exp: Experiment, consumer: Any, method: str, *args: Any) -> None:
        try:
            getattr(consumer, method)(*args)
        except Exception as exc:
            log.exception("experiment %s: tick consumer %r.%s failed; removed", exp.id, consumer, method)
            exp.warnings.append(f"{type(consumer).__name__}.{method} failed: {type(exc).__name__}: {exc}; removed")
            if consumer in exp.consumers:
                exp.consumers.remove(consumer)

    async def _pump_ticks(self, exp: Experiment) -> None:
        """Feed the consumers that live on the event loop (the threaded ones have their RingDrain)."""
        reader = exp.ring.reader(from_start=True)
        interval = self.settings.stream.interval_ms / 1000.0
        while True:
            ended = exp._ended.is_set()
            rows, first, dropped = reader.read()
            if len(rows) or dropped:
                for c in list(exp.consumers):
                    if not getattr(c, "threaded", False):
                        self._call(exp, c, "on_rows", rows, first, dropped)
            if ended:
                return
            await asyncio.sleep(interval)

    async def _finish(self, exp: Experiment, reason: str, detail: str, t: float | None = None,
                      failed: bool = False) -> None:
        if exp._ended.is_set() or exp.end_reason is not None:
            return
        exp.end_reason = reason if reason in STOP_REASONS else "error"
        exp.end_detail, exp.ended_at = detail, _now()
        exp.state = "failed" if failed else "stopped"
        exp._ended.set()
        if exp._started and not exp._started.done():
            exp._started.set_exception(DeviceError(detail))
        await exp._attached.wait()   # an end in the first cycles still reaches every consumer, ring intact
        if exp._pump is not None:
            await self._end_consumers(exp, t)
        if exp.proc is not None:
            try:
                asyncio.get_running_loop().remove_reader(exp.proc.events.fileno())
            except (ValueError, OSError):
                pass
            await asyncio.to_thread(exp.proc.close, 5.0)
        if not self.running():   # warm the next spare now, not beside a running loop (LoopPool)
            self._pool.refill()
        if exp.ring is not None:
            if self.estop_hooks is not None:
                self.estop_hooks.remove_ring(exp.id)
            ring, exp.ring = exp.ring, None
            ring.unlink()
            ring.close()
        log.info("experiment %s ended: %s %s", exp.id, exp.end_reason, detail)

    async def _end_consumers(self, exp: Experiment, t: float | None) -> None:
        """Last rows, the stop event and the end to every consumer (once the pump exists); the threaded
        consumers get theirs from their own thread, which is joined before the ring goes."""
        for d in exp.drains:
            d.finish(t, exp.end_reason, exp.end_detail)
        await exp._pump
        for c in list(exp.consumers):
            if not getattr(c, "threaded", False):
                self._call(exp, c, "on_event", t, "stopped", {"reason": exp.end_reason, "detail": exp.end_detail})
                self._call(exp, c, "on_end", exp.end_reason, exp.end_detail)
        for d in exp.drains:
            await asyncio.to_thread(d.join)

    async def wait_ended(self, exp: Experiment, timeout: float = 5.0) -> bool:
        try:
            await asyncio.wait_for(exp._ended.wait(), timeout)
            return True
        except asyncio.TimeoutError:
            return False

    # ---- commands
    async def stop(self, exp: Experiment, reason: str = "stopped", detail: str = "") -> Experiment:
        if exp.running:
            try:
                exp.send(Stop(reason, detail))
            except Conflict:
                await self._finish(exp, "error", "the loop process is gone")
            if not await self.wait_ended(exp, 5.0):
                exp.proc.proc.kill()
                await self._finish(exp, reason, detail + " (loop process killed: it did not stop in 5 s)")
        return exp

    def _require_running(self, exp: Experiment) -> None:
        if self.estop["latched"]:
            raise Conflict("the E-stop is latched")
        if exp.state != "running":
            raise Conflict(f"experiment {exp.id} is {exp.state}" + (f" ({exp.end_reason})" if exp.end_reason else ""))

    async def set_setpoint(self, exp: Experiment, body: dict[str, Any]) -> dict[str, Any]:
        """Plan a setpoint from the reference in force and send it (see :mod:`server.setpoints`)."""
        self._require_running(exp)
        last = exp.ring.latest(1) if exp.ring is not None else np.empty((0, 0))
        if not len(last):
            raise Conflict(f"experiment {exp.id} has not run its first cycle yet; try again")
        t0 = float(last[0, 0]) + LEAD
        if exp.schedule is not None:
            start = exp.schedule.sample(t0)
        else:
            idx = telemetry.index(exp.kind)
            names = ("setpoint",) if exp.kind == "flexible_arm" else ("sp_theta1", "sp_theta2", "sp_d3")
            start = last[0, [idx[n] for n in names]]
        schedule, payload = await asyncio.to_thread(plan, exp.rig, body, start, t0)
        exp.send(SetReference(ScheduleReference(schedule), payload))
        exp.schedule, exp.setpoint = schedule, payload
        return payload

    def gains(self, exp: Experiment) -> dict[str, Any]:
        return jsonable(exp.controller.gains())

    async def set_gains(self, exp: Experiment, gains: dict | None, weights: dict | None,
                        force: bool = False) -> dict[str, Any]:
        self._require_running(exp)
        if (gains is None) == (weights is None):
            raise InputError("give exactly one of 'gains' (the controller's matrices) or 'weights' (Q, R to design from)")
        check_finite(gains if gains is not None else weights, "gains" if gains is not None else "weights")
        old = exp.controller
        if gains is not None:
            new = await asyncio.to_thread(old.with_gains, gains, force=force)
        else:
            new = await asyncio.to_thread(old.with_weights, weights)
        # the design guard (controllers.guard): stable for every hub the rig has been, and a tachometer gain
        # below 2·J_eff/h; a 422 in words otherwise (typed gains may force it, as the nominal check)
        # (forced gains skip it: the operator has overruled the checks, and a release to zero gains must not wait)
        robust = [] if force and gains is not None else await asyncio.to_thread(
            self._robust, exp, new, "gains" if gains is not None else "weights", False)
        out = jsonable(new.gains())
        if robust:
            out["robustness"] = jsonable(robust)
        exp.send(SetController(new, {"gains": out, "force": force, "weights": jsonable(weights)}))
        exp.controller = new
        return out

    def _robust(self, exp: Experiment, ctl: Any, field: str, force: bool) -> list[dict[str, Any]]:
        from controllers.guard import check_robust

        return check_robust(ctl, self.hub_inertias(exp.rig), field=field, force=force,
                            where=f"the hubs of rig {exp.rig.name!r} and its stored versions")

    def estop_now(self, by: str) -> dict[str, Any]:
        """Set the E-stop flag in every running experiment's ring, now, from any thread.

        Needs neither the event loop nor the command pipes: each loop reads its
        flag at the start of its next cycle and writes zero torque. Then latch
        with :meth:`trigger_estop` on the event loop (which also sends a
        ``Stop`` through the pipe, in case a loop never reads its ring again).
        Returns ``{"flagged": [ids], "seq": {id: the ring's write_seq when flagged}}``.
        """
        self._estop_requested = True     # first: a start() that registers its ring after this sees it
        flagged, seqs = [], {}
        for exp in list(self.experiments.values()):
            ring = exp.ring
            if not exp.running or ring is None:
                continue
            try:
                seqs[exp.id] = ring.request_estop()
                flagged.append(exp.id)
            except (TypeError, ValueError):   # the ring was closed meanwhile: that experiment has ended
                pass
        self.estop_requests += 1
        return {"flagged": flagged, "seq": seqs, "by": by}

    async def trigger_estop(self, by: str) -> dict[str, Any]:
        """Flag every ring (:meth:`estop_now`, before any await), latch, then wait for the loops to stop."""
        self.estop_now(by)
        running = self.running()
        if not self.estop["latched"]:
            self.estop.update(latched=True, since=_now(), by=by, stopped=[e.id for e in running])
        else:
            self.estop["stopped"] = sorted(set(self.estop["stopped"]) | {e.id for e in running})
        await asyncio.gather(*(self.stop(e, "estop", f"E-stop by {by}") for e in running))
        return dict(self.estop)

    def _estop_flagged(self) -> bool:
        """Has an E-stop been requested since the last reset, here or at the endpoint's process?"""
        return self._estop_requested or (self.estop_hooks is not None and self.estop_hooks.requested())

    def reset_estop(self) -> dict[str, Any]:
        if self.estop_hooks is not None:
            self.estop_hooks.reset()
        self._estop_requested = False
        self.estop.update(latched=False, since=None, by=None, stopped=[])
        return dict(self.estop)

    async def close(self) -> None:
        """Stop every experiment (reason ``stopped``), then the spare process."""
        self._closing = True
        await asyncio.gather(*(self.stop(e, "stopped", "server shutting down") for e in self.running()))
        await asyncio.to_thread(self._pool.close)


class RingDrain(threading.Thread):
    """Feeds one ``threaded`` tick consumer from its own :class:`server.ring.RingReader`, on its own thread.

    Reads the ring every ``interval`` s (the consumer's ``drain_interval_s``,
    default 50 ms) whatever the event loop is doing; :meth:`finish` (from the
    event loop, once the loop process has stopped) makes it read the last
    rows, then deliver the ``stopped`` event and ``on_end`` from this thread.
    A consumer that raises is logged, named in the experiment's warnings and
    fed no more.
    """

    def __init__(self, exp: Experiment, consumer: Any, on_error: Callable[..., None]):
        super().__init__(name=f"drain-{type(consumer).__name__}-{exp.id[:8]}", daemon=True)
        self.exp, self.consumer, self.on_error = exp, consumer, on_error
        self.reader = exp.ring.reader(from_start=True)
        self.interval = float(getattr(consumer, "drain_interval_s", 0.05))
        self._end = threading.Event()
        self._end_args: tuple = (None, "stopped", "")
        self.failed = False

    def finish(self, t: float | None, reason: str | None, detail: str) -> None:
        self._end_args = (t, reason, detail)
        self._end.set()

    def _call(self, method: str, *args: Any) -> None:
        if self.failed:
            return
        try:
            getattr(self.consumer, method)(*args)
        except Exception as exc:
            self.failed = True
            log.exception("experiment %s: tick consumer %r.%s failed; removed", self.exp.id, self.consumer, method)
            self.on_error(self.exp, self.consumer, method, exc)

    def run(self) -> None:
        while True:
            ending = self._end.is_set()
            rows, first, dropped = self.reader.read()
            if len(rows) or dropped:
                self._call("on_rows", rows, first, dropped)
            if ending:
                break
            self._end.wait(self.interval)
        t, reason, detail = self._end_args
        self._call("on_event", t, "stopped", {"reason": reason, "detail": detail})
        self._call("on_end", reason, detail)
