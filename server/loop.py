"""The control loop: :class:`LoopRunner` alone owns the clock and the driver.

One cycle, :meth:`LoopRunner.run_once`::

    apply queued commands (setpoint, new controller, stop)   ← between two cycles
    y = driver.read()                     measurement (reused buffer)
    r = reference(t)                      [r, ṙ, r̈] (3n,): setpoint and its feed-forward
    u = controller.step(y, r)             command (already clipped by the controller)
    interlocks: u clipped to the rig's limits, soft joint limits, watchdog, non-finite guard
    driver.write(u)
    append one tick row to the ring       columns of drivers.telemetry

Timing (:meth:`run`): cycle k is due at ``t0 + k·T``; the clock sleeps to
``spin`` before the deadline and spins the rest. A cycle whose work ends after
the next deadline is an *overrun*; one that ends more than a whole period
late re-anchors the schedule instead of bursting to catch up (the plant's time
is counted in cycles, so nothing is lost but wall-clock phase).

The E-stop does not queue behind commands: the runner reads a flag (the
ring's ``I_ESTOP`` word in shared memory, :meth:`server.ring.TickRing.request_estop`)
at the start of every cycle, and the first cycle that sees it set writes zero
and stops with reason ``estop``.

Interlocks, each ending the experiment with a reason (``STOP_REASONS``):
``driver-timeout`` after ``watchdog_cycles`` cycles in a row of stale data
(a measurement not fresh and not just one cycle old, ``Measurement.age``); ``limit`` when a joint leaves its soft limits by more than
``limit_margin``; ``error`` on a device fault, a non-finite measurement or
command, or a controller exception. The stopping cycle writes zero to the
driver and records that zero in its tick; after an ``error`` stop the
driver's :meth:`~drivers.base.Driver.fault_report` (e.g. a drive's 0x603F,
read by SDO) is added to the detail. Device events the driver queues (a
CANopen EMCY) are forwarded as ``notify("device", …)`` between cycles.

Tests drive :meth:`run_once` with :class:`FakeClock`; nothing sleeps.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from drivers import telemetry
from drivers.base import Command, Driver, command_limits, n_outputs
from plant.rig import Rig

STOP_REASONS = ("stopped", "estop", "driver-timeout", "limit", "web-process-died", "error", "crashed")


# --------------------------------------------------------------------------- clocks
class MonotonicClock:
    """CLOCK_MONOTONIC (shared by all processes), sleep-then-spin to a deadline."""

    def __init__(self, spin: float = 200e-6):
        self.spin = spin

    @staticmethod
    def now() -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        d = deadline - time.monotonic() - self.spin
        if d > 0:
            time.sleep(d)
        while time.monotonic() < deadline:
            pass


class FakeClock:
    """A clock tests move by hand: ``sleep_until`` jumps to the deadline."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)

    def advance(self, dt: float) -> None:
        self.t += dt


# --------------------------------------------------------------------------- commands (picklable)
@dataclass(frozen=True)
class SetReference:
    """New reference (``server.setpoints.ScheduleReference``): ``begin(t, current)`` once when
    applied, then ``sample(t, out)`` fills [r, ṙ, r̈] (3n,) every cycle."""

    reference: Any
    payload: dict


@dataclass(frozen=True)
class SetController:
    """A new controller (same rig) replacing the running one; state carried over."""

    controller: Any
    payload: dict


@dataclass(frozen=True)
class Stop:
    reason: str = "stopped"
    detail: str = ""


class _Hold:
    """Reference that holds a constant value (zero rate and acceleration)."""

    def __init__(self, value: np.ndarray):
        self.value = np.array(value, dtype=float).reshape(-1)

    def begin(self, t: float, current: np.ndarray) -> None:
        pass

    def sample(self, t: float, out: np.ndarray) -> None:
        n = self.value.shape[0]
        out[:n] = self.value
        out[n:] = 0.0


def soft_limits(rig: Rig) -> np.ndarray:
    """(n_pos, 2) [lo, hi] per measured position: SCARA joints from ``[limits]`` and the
    stroke; the arm's hub angle from ``[limits] theta`` in the rig file, else ±π rad."""
    if rig.kind == "scara":
        return np.array([rig.limits.theta1, rig.limits.theta2, (0.0, rig.link3.stroke)], dtype=float)
    lim = (rig.extras.get("limits") or {}).get("theta", (-math.pi, math.pi))
    return np.array([tuple(lim)], dtype=float)


# --------------------------------------------------------------------------- the runner
class LoopRunner:
    """Read → step → write → tick, one cycle per :meth:`run_once`.

    Parameters
    ----------
    driver : an open :class:`drivers.base.Driver`
    controller : object with ``step(y, setpoint) -> command`` (see ``controllers``)
    period : s, the rig's sample time
    clock : :class:`MonotonicClock` or :class:`FakeClock`
    rig : the rig (limits, tick layout)
    ring : :class:`server.ring.TickRing` or anything with ``append(row)`` (None: no ticks)
    setpoint : initial reference value, (1,) arm [θ] or (3,) SCARA [θ₁, θ₂, d₃];
        default: the first measured position (hold where the rig is). The
        controller gets the full reference [r, ṙ, r̈] (3n,); the tick records r.
    watchdog_cycles : consecutive cycles without fresh data before ``driver-timeout``
    limit_margin : rad or m beyond the soft limits before the ``limit`` stop
    notify : ``notify(kind, payload)`` for applied commands and the stop (off the hot path)
    estop : (1,) int array read every cycle, nonzero = E-stop (default: the ring's ``estop_flag``
        if it has one, else none)
    """

    def __init__(self, driver: Driver, controller: Any, period: float, clock: Any, *, rig: Rig,
                 ring: Any = None, setpoint: np.ndarray | None = None, watchdog_cycles: int = 3,
                 limit_margin: float = 0.01, notify: Callable[[str, dict], None] | None = None,
                 estop: np.ndarray | None = None):
        self.driver, self.controller, self.period, self.clock, self.rig = driver, controller, period, clock, rig
        self.ring = ring
        self._estop = estop if estop is not None else getattr(ring, "estop_flag", None)
        self.watchdog_cycles = max(1, int(watchdog_cycles))
        self.notify = notify or (lambda kind, payload: None)
        self.kind = rig.kind
        self._arm = rig.kind == "flexible_arm"
        self._lim = command_limits(rig)
        self._nlim = -self._lim
        self._soft = soft_limits(rig)
        self._soft_lo = self._soft[:, 0] - limit_margin
        self._soft_hi = self._soft[:, 1] + limit_margin
        self._npos = self._soft.shape[0]
        self._below = np.zeros(self._npos, dtype=bool)     # preallocated: the checks allocate nothing
        self._above = np.zeros(self._npos, dtype=bool)
        self._finite_y = np.zeros(n_outputs(rig), dtype=bool)
        self._finite_u = np.zeros(len(rig.input_channels), dtype=bool)
        self._ny = n_outputs(rig)
        self._cmd = Command(np.zeros(len(rig.input_channels)))
        n_sp = 1 if self._arm else 3
        self._ref = np.zeros(3 * n_sp)      # [r, ṙ, r̈]
        self._sp = self._ref[:n_sp]         # view: the setpoint recorded in the tick
        self._reference = None if setpoint is None else _Hold(setpoint)
        self._inbox: collections.deque = collections.deque()
        self._tell_age = hasattr(controller, "data_age")   # a controller with this attribute is told each cycle
        self._dev_events = getattr(driver, "events", None)   # device events (EMCY …), forwarded between cycles
        self._stop: tuple[str, str] | None = None
        cols = telemetry.index(self.kind)
        self._row = np.full(len(cols), np.nan)
        self._age_col = cols["data_age"]
        self._c = cols
        if self._arm:
            from plant.flexarm.model import arm_model
            from plant.flexarm.strain import strain_inverse

            m = arm_model(rig)
            ok = m.C_eps.shape[0] >= m.n_modes == 2
            self._q_pinv = np.ascontiguousarray(strain_inverse(m.C_eps).pinv) if ok else None
            self._q = np.zeros(2)
            self._y_cols = [cols["theta"], cols["theta_dot"]] + [cols[f"eps{k}"] for k in (1, 2, 3)][:self._ny - 2]
            self._est_cols = [cols[n] for n in ("theta_hat", "q1_hat", "q2_hat", "theta_dot_hat", "q1_dot_hat",
                                                "q2_dot_hat")]
        else:
            self._y_cols = [cols[n] for n in ("theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")]
            self._a1, self._a2 = rig.link1.length, rig.link2.length
        self._y0 = self._y_cols[0]
        # counters
        self.cycles = 0
        self.overruns = 0
        self.late_1ms = 0
        self.stale = 0
        self._stale_run = 0
        self.t0 = math.nan
        self.deadline = math.nan
        self._last_start = math.nan
        self.stop_reason: str | None = None
        self.stop_detail = ""
        self.stopped = False

    # ---- commands, thread-safe (deque append), applied at the start of the next cycle
    def submit(self, command: SetReference | SetController | Stop) -> None:
        self._inbox.append(command)

    def request_stop(self, reason: str = "stopped", detail: str = "") -> None:
        self._inbox.append(Stop(reason, detail))

    def _apply(self, cmd: Any, t: float) -> None:
        if isinstance(cmd, Stop):
            if self._stop is None:
                self._stop = (cmd.reason if cmd.reason in STOP_REASONS else "stopped", cmd.detail)
        elif isinstance(cmd, SetReference):
            cmd.reference.begin(t, self._sp.copy())
            self._reference = cmd.reference
            self.notify("applied", {"kind": "setpoint", "t": t, "cycle": self.cycles, "payload": cmd.payload})
        elif isinstance(cmd, SetController):
            new = cmd.controller
            try:
                if hasattr(new, "transfer_state"):
                    new.transfer_state(self.controller)
            except Exception as exc:   # keep running the old controller
                self.notify("refused", {"kind": "gains", "t": t, "cycle": self.cycles, "error": str(exc)})
                return
            self.controller = new
            self._tell_age = hasattr(new, "data_age")
            self.notify("applied", {"kind": "gains", "t": t, "cycle": self.cycles, "payload": cmd.payload})

    def _halt(self, reason: str, detail: str) -> None:
        if self._stop is None:
            self._stop = (reason, detail)

    # ---- one cycle
    def run_once(self) -> bool:
        """Run one cycle; False once the loop has stopped (the last cycle wrote zero)."""
        if self.stopped:
            return False
        clock = self.clock
        start = clock.now()
        if self.cycles == 0:
            self.t0 = self.deadline = self._last_start = start
        t = start - self.t0
        lateness = start - self.deadline
        period = start - self._last_start if self.cycles else self.period
        self._last_start = start
        if self._estop is not None and self._estop[0] and self._stop is None:
            self._stop = ("estop", "E-stop flag set in shared memory")
        while self._inbox:
            self._apply(self._inbox.popleft(), t)

        m = self.driver.read()
        y = m.y
        if self._dev_events:
            self._forward_events(t)
        age = 0 if m.fresh else (1 if m.age == 1 else max(2, m.age))   # a bare fresh = False is stale
        if self._tell_age:
            self.controller.data_age = age
        if m.fresh or age == 1:   # one cycle old (a device answering late) is not stale
            self._stale_run = 0
        else:
            self._stale_run += 1
            self.stale += 1
            if self._stale_run >= self.watchdog_cycles:
                detail = self.driver.health().detail
                self._halt("driver-timeout", f"no fresh data for {self._stale_run} cycles"
                           + (f" ({detail})" if detail else ""))
        if m.fault is not None:
            self._halt("error", m.fault)
        if self.cycles == 0:
            if self._reference is None:
                self._reference = _Hold(y[:self._npos])
            self._reference.begin(t, y[:self._npos].copy())
            if hasattr(self.controller, "reset"):
                self.controller.reset(y)
        self._reference.sample(t, self._ref)

        u = self._cmd.u
        if self._stop is None:
            if not np.isfinite(y, out=self._finite_y).all():
                self._halt("error", f"non-finite measurement {y.tolist()}")
            else:
                try:
                    u[:] = self.controller.step(y, self._ref)
                except Exception as exc:
                    self._halt("error", f"controller failed: {type(exc).__name__}: {exc}")
                if self._stop is None and not np.isfinite(u, out=self._finite_u).all():
                    self._halt("error", f"controller returned a non-finite command {u.tolist()}")
            pos = y[:self._npos]
            np.less(pos, self._soft_lo, out=self._below)
            np.greater(pos, self._soft_hi, out=self._above)
            if self._stop is None and (self._below.any() or self._above.any()):
                i = int(np.argmax(self._below | self._above))
                self._halt("limit", f"{telemetry.names(self.kind)[self._y_cols[i]]} = {pos[i]:.4g} outside the "
                           f"soft limits [{self._soft[i, 0]:.4g}, {self._soft[i, 1]:.4g}]")
        if self._stop is not None:
            u[:] = 0.0
        else:
            np.clip(u, self._nlim, self._lim, out=u)
        self.driver.write(self._cmd)

        self._row[self._age_col] = age
        self._tick(t, lateness, period, y, u)
        self.cycles += 1
        end = clock.now()
        self.deadline += self.period
        if end > self.deadline:
            self.overruns += 1
            if end > self.deadline + self.period:
                self.deadline = end
        if lateness > 1e-3:
            self.late_1ms += 1
        if self._stop is not None:
            self.stopped = True
            self.stop_reason, self.stop_detail = self._stop
            if self.stop_reason == "error":   # zero is written: now the devices may be asked what happened
                self.stop_detail = self._with_fault_report(self.stop_detail)
            if self._dev_events:
                self._forward_events(t)
            self.notify("stopped", {"reason": self.stop_reason, "detail": self.stop_detail, "t": t,
                                    "cycle": self.cycles - 1})
            return False
        return True

    def _forward_events(self, t: float) -> None:
        ev = self._dev_events
        while ev:
            e = ev.popleft()
            self.notify("device", {"kind": e.get("kind", "device"), "t": t, "cycle": self.cycles,
                                   "payload": e.get("payload")})

    def _with_fault_report(self, detail: str) -> str:
        try:
            report = self.driver.fault_report()
        except Exception as exc:   # the report is a courtesy: the stop stands whatever it does
            report = f"the fault report failed: {type(exc).__name__}: {exc}"
        return f"{detail}; {report}" if report else detail

    def run(self) -> str:
        """Cycle until stopped; returns the stop reason."""
        while self.run_once():
            self.clock.sleep_until(self.deadline)
        return self.stop_reason or "stopped"

    # ---- telemetry row
    def _tick(self, t: float, lateness: float, period: float, y: np.ndarray, u: np.ndarray) -> None:
        row, c = self._row, self._c
        row[0], row[1], row[2], row[3] = t, self.cycles, period, lateness
        for i, col in enumerate(self._y_cols):
            row[col] = y[i]
        ctl = self.controller
        if self._arm:
            row[c["torque"]] = u[0]
            row[c["setpoint"]] = self._sp[0]
            q = getattr(ctl, "q_measured", None)
            if q is None and self._q_pinv is not None:
                np.dot(self._q_pinv, y[2:], out=self._q)
                q = self._q
            if q is not None:
                row[c["q1"]], row[c["q2"]] = q[0], q[1]
            est = getattr(ctl, "estimate", None)
            if est is not None:
                for i, col in enumerate(self._est_cols[:len(est)]):
                    row[col] = est[i]
        else:
            row[c["tau1"]], row[c["tau2"]], row[c["f3"]] = u[0], u[1], u[2]
            row[c["sp_theta1"]], row[c["sp_theta2"]], row[c["sp_d3"]] = self._sp[0], self._sp[1], self._sp[2]
            t1, t12 = y[0], y[0] + y[1]   # plant.scara.kinematics.forward, inlined (no allocation)
            row[c["x"]] = self._a1 * math.cos(t1) + self._a2 * math.cos(t12)
            row[c["y"]] = self._a1 * math.sin(t1) + self._a2 * math.sin(t12)
            row[c["z"]] = y[2]
        if self.ring is not None:
            self.ring.append(row)
