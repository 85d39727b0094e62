"""LoopRunner.run_once() with a fake clock: the cycle, commands between cycles, interlocks, timing."""

from __future__ import annotations


import numpy as np
import pytest

from drivers import telemetry
from drivers.base import Command, Driver, DriverOptions, Health, Measurement
from drivers.registry import make_driver
from plant.rig import load_rig
from server.loop import FakeClock, LoopRunner, SetController, SetReference, Stop
from server.setpoints import ScheduleReference, plan
from srvhelp import controllers, tweaked_gains

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


class Ticks:
    """A ring stand-in that keeps every row."""

    def __init__(self):
        self.rows = []

    def append(self, row):
        self.rows.append(row.copy())

    def col(self, kind, name):
        return np.array([r[telemetry.index(kind)[name]] for r in self.rows])


class FakeDriver(Driver):
    """Replays a scripted measurement; records every command; can go stale, fault or be slow."""

    Options = DriverOptions

    def __init__(self, rig, clock=None, read_time=0.0):
        super().__init__(rig)
        self.m = Measurement(np.zeros(5 if rig.kind == "flexible_arm" else 6))
        self.m.y[2:] = 0.0
        self.written = []
        self.clock, self.read_time = clock, read_time
        self.stale_from = None
        self.reads = 0

    def _open(self):
        pass

    def _close(self):
        pass

    def read(self):
        self.reads += 1
        if self.clock is not None:
            self.clock.advance(self.read_time)
        self.m.fresh = self.stale_from is None or self.reads < self.stale_from
        return self.m

    def write(self, command: Command):
        self.written.append(command.u.copy())

    def health(self):
        return Health(True, "open")


def runner(rig=ARM, driver=None, controller=None, clock=None, **kw):
    clock = clock or FakeClock()
    driver = driver or make_driver("sim", rig, {"seed": 1}).open()
    ctl = controller or controllers().make_controller("pd" if rig.kind == "flexible_arm" else "pid", rig)
    ticks = Ticks()
    return LoopRunner(driver, ctl, rig.sampling.period, clock, rig=rig, ring=ticks, **kw), clock, ticks


def cycle(r, clock, n):
    for _ in range(n):
        assert r.run_once()
        clock.sleep_until(r.deadline)


def test_one_tick_per_cycle_in_the_telemetry_layout():
    r, clock, ticks = runner()
    cycle(r, clock, 100)
    assert r.cycles == 100 and len(ticks.rows) == 100
    assert ticks.rows[0].shape == (len(telemetry.names("flexible_arm")),)
    assert np.array_equal(ticks.col("flexible_arm", "cycle"), np.arange(100))
    assert np.allclose(ticks.col("flexible_arm", "t"), np.arange(100) * 1e-3)
    assert np.allclose(ticks.col("flexible_arm", "period"), 1e-3) and (ticks.col("flexible_arm", "lateness") == 0).all()
    assert r.overruns == 0
    # q1, q2 from the strains (the stand-in controller reports none), estimates absent → NaN
    assert np.isfinite(ticks.col("flexible_arm", "q1")).all()
    assert np.isnan(ticks.col("flexible_arm", "theta_hat")).all()


def test_setpoint_applies_between_cycles_and_the_arm_follows():
    r, clock, ticks = runner()
    cycle(r, clock, 10)
    sched, payload = plan(ARM, {"theta": 0.4, "duration": 0.0}, np.array([0.0]), t0=clock.now() - r.t0)
    events = []
    r.notify = lambda kind, p: events.append((kind, p))
    r.submit(SetReference(ScheduleReference(sched), payload))
    sp = ticks.col("flexible_arm", "setpoint")
    assert (sp == sp[0]).all()            # nothing changes until the next cycle
    cycle(r, clock, 4000)
    sp = ticks.col("flexible_arm", "setpoint")
    assert sp[9] == 0.0 and sp[10] == 0.4
    assert events[0][0] == "applied" and events[0][1]["cycle"] == 10 and events[0][1]["kind"] == "setpoint"
    theta = ticks.col("flexible_arm", "theta")
    assert abs(theta[-500:].mean() - 0.4) < 0.05


def test_smooth_move_is_quintic_from_the_current_reference():
    r, clock, ticks = runner(rig=SCARA)
    cycle(r, clock, 5)
    start = ticks.rows[-1][[telemetry.index("scara")[c] for c in ("sp_theta1", "sp_theta2", "sp_d3")]]
    sched, p = plan(SCARA, {"theta1": 0.5, "theta2": 0.2, "d3": 0.3, "duration": 1.0}, start, t0=0.005)
    T = p["duration"]
    assert T >= 1.0
    r.submit(SetReference(ScheduleReference(sched), p))
    cycle(r, clock, int(T * 1000) + 200)
    sp1 = ticks.col("scara", "sp_theta1")[5:]
    half = int(round(T * 500))
    assert sp1[0] == pytest.approx(start[0]) and sp1[half] == pytest.approx((start[0] + 0.5) / 2, abs=2e-3)
    assert sp1[-1] == pytest.approx(0.5) and (np.diff(sp1) >= -1e-12).all()
    x, y = ticks.col("scara", "x")[-1], ticks.col("scara", "y")[-1]
    from plant.scara.kinematics import forward

    q = ticks.rows[-1][[telemetry.index("scara")[c] for c in ("theta1", "theta2", "d3")]]
    assert np.allclose(forward(SCARA, q)[:2], [x, y])


def test_controller_swap_keeps_state_and_is_logged():
    r, clock, ticks = runner()
    cycle(r, clock, 50)
    old = r.controller
    change, _ = tweaked_gains(old.gains(), 2.0)
    new = old.with_gains(change)
    events = []
    r.notify = lambda kind, p: events.append((kind, p))
    r.submit(SetController(new, {"gains": change}))
    cycle(r, clock, 1)
    assert r.controller is new
    assert events == [("applied", {"kind": "gains", "t": pytest.approx(0.05), "cycle": 50,
                                   "payload": {"gains": change}})]


def test_stop_writes_zero_and_records_it():
    drv = FakeDriver(ARM)
    drv.m.y[0] = -0.5   # far from the setpoint: the controller pushes
    r, clock, ticks = runner(driver=drv, setpoint=np.array([0.5]))
    cycle(r, clock, 3)
    assert drv.written[-1][0] > 0
    r.submit(Stop("stopped", "test"))
    assert r.run_once() is False
    assert r.stopped and r.stop_reason == "stopped" and drv.written[-1][0] == 0.0
    assert ticks.col("flexible_arm", "torque")[-1] == 0.0
    assert r.run_once() is False and len(drv.written) == 4


def test_watchdog_zero_torque_after_stale_cycles():
    drv = FakeDriver(ARM)
    drv.m.y[0] = -0.2
    r, clock, ticks = runner(driver=drv, setpoint=np.array([0.5]), watchdog_cycles=3)
    cycle(r, clock, 20)
    drv.stale_from = drv.reads + 1
    n = 0
    while r.run_once():
        n += 1
        clock.sleep_until(r.deadline)
    assert n == 2 and r.stop_reason == "driver-timeout" and "3 cycles" in r.stop_detail
    assert drv.written[-1][0] == 0.0 and r.stale == 3


def test_a_single_stale_cycle_is_tolerated():
    drv = FakeDriver(ARM)
    r, clock, ticks = runner(driver=drv)
    for k in range(300):
        drv.m.fresh = True
        drv.stale_from = drv.reads + 1 if k % 7 == 0 else None
        assert r.run_once()
        clock.sleep_until(r.deadline)
    assert r.stale == 43 and not r.stopped


def test_device_fault_stops_with_error():
    drv = FakeDriver(ARM)
    r, clock, _ = runner(driver=drv)
    cycle(r, clock, 5)
    drv.m.fault = "amplifier 'amplifier' reports the CiA 402 fault state"
    assert r.run_once() is False and r.stop_reason == "error" and "CiA 402" in r.stop_detail


class ReportingDriver(FakeDriver):
    """A fake driver with a fault report (asked only after the zero is written) that may fail."""

    def __init__(self, rig, report="0x603F = 0x2310", fail=False):
        super().__init__(rig)
        self.report, self.fail, self.asked_after = report, fail, None

    def fault_report(self):
        self.asked_after = len(self.written)
        if self.fail:
            raise RuntimeError("no SDO answer")
        return self.report


def test_device_events_are_forwarded_before_the_stop_and_the_fault_report_ends_the_detail():
    drv = ReportingDriver(ARM)
    seen = []
    r, clock, _ = runner(driver=drv, notify=lambda kind, payload: seen.append((kind, payload)))
    cycle(r, clock, 3)
    drv.events.append({"kind": "emcy", "payload": {"code": 0x2310}})
    drv.m.fault = "amplifier 'amplifier' (id 1): EMCY 0x2310 continuous over-current"
    assert r.run_once() is False
    assert [k for k, _ in seen] == ["device", "stopped"]
    assert seen[0][1] == {"kind": "emcy", "t": pytest.approx(0.003), "cycle": 3, "payload": {"code": 0x2310}}
    assert r.stop_detail == "amplifier 'amplifier' (id 1): EMCY 0x2310 continuous over-current; 0x603F = 0x2310"
    assert seen[1][1]["detail"] == r.stop_detail
    assert drv.asked_after == 4 and drv.written[-1][0] == 0.0, "asked once the stopping cycle wrote zero"
    assert not drv.events


def test_a_failing_fault_report_does_not_hide_the_stop():
    drv = ReportingDriver(ARM, fail=True)
    r, clock, _ = runner(driver=drv)
    cycle(r, clock, 2)
    drv.m.fault = "amplifier fault"
    assert r.run_once() is False and r.stop_reason == "error"
    assert r.stop_detail == "amplifier fault; the fault report failed: RuntimeError: no SDO answer"


def test_no_fault_report_for_other_stops():
    drv = ReportingDriver(ARM)
    r, clock, _ = runner(driver=drv)
    cycle(r, clock, 2)
    r.request_stop("stopped", "by the operator")
    assert r.run_once() is False and r.stop_detail == "by the operator" and drv.asked_after is None


@pytest.mark.parametrize("rig,y,name", [(ARM, [3.3, 0, 0, 0, 0], "theta"),
                                        (SCARA, [0, 1.7, 0.2, 0, 0, 0], "theta2"),
                                        (SCARA, [0, 0, -0.05, 0, 0, 0], "d3")])
def test_soft_limit_stop(rig, y, name):
    drv = FakeDriver(rig)
    r, clock, ticks = runner(rig=rig, driver=drv, setpoint=np.zeros(1 if rig is ARM else 3))
    cycle(r, clock, 3)
    drv.m.y[:] = y
    assert r.run_once() is False
    assert r.stop_reason == "limit" and name in r.stop_detail
    assert (drv.written[-1] == 0).all()


class Wild:
    """A controller that misbehaves on demand."""

    def __init__(self, out):
        self.out = out

    def step(self, y, sp):
        if isinstance(self.out, Exception):
            raise self.out
        return self.out


def test_torque_is_clipped_to_the_rig():
    drv = FakeDriver(SCARA)
    r, clock, ticks = runner(rig=SCARA, driver=drv, controller=Wild(np.array([1e6, -1e6, 1e6])))
    cycle(r, clock, 2)
    assert np.array_equal(drv.written[-1], [300.0, -100.0, 500.0])


@pytest.mark.parametrize("out,needle", [(np.array([np.nan]), "non-finite"), (ZeroDivisionError("x"), "controller failed")])
def test_bad_controller_stops_with_error(out, needle):
    drv = FakeDriver(ARM)
    r, clock, _ = runner(driver=drv, controller=Wild(out))
    assert r.run_once() is False
    assert r.stop_reason == "error" and needle in r.stop_detail and drv.written[-1][0] == 0.0


def test_overruns_and_re_anchoring_with_a_slow_driver():
    clock = FakeClock()
    drv = FakeDriver(ARM, clock=clock, read_time=0.0004)
    r, clock, ticks = runner(driver=drv, clock=clock)
    cycle(r, clock, 10)
    assert r.overruns == 0
    assert np.allclose(ticks.col("flexible_arm", "period")[1:], 1e-3)
    drv.read_time = 0.0015          # each read now takes 1.5 periods
    cycle(r, clock, 10)
    assert r.overruns == 10
    periods = ticks.col("flexible_arm", "period")[11:]
    assert np.allclose(periods, 1.5e-3)        # re-anchored: no burst of catch-up cycles
    drv.read_time = 0.0
    cycle(r, clock, 5)
    assert r.overruns == 10


def test_canopen_watchdog_zero_torque_within_five_cycles(channel):
    """The emulator goes silent: the loop commands zero within 5 SYNCs and stops with driver-timeout."""
    drv = make_driver("canopen", ARM, {"channel": channel, "response_timeout_ms": 20,
                                       "emulator": {"seed": 2}}).open()
    emu = drv.emulator
    r, clock, ticks = runner(driver=drv, setpoint=np.array([0.3]), watchdog_cycles=3)
    try:
        cycle(r, clock, 200)
        assert emu.commands(1)[-1][2] != 0.0
        emu.silence()
        silent_at = emu.syncs
        while r.run_once():
            clock.sleep_until(r.deadline)
        assert r.stop_reason == "driver-timeout"
        # the emulator answers a request after every frame sent before it: the final RPDO is logged
        after = [(s, v) for s, sig, v in emu.commands(50) if s > silent_at]
        assert after and after[-1][1] == 0.0 and after[-1][0] - silent_at <= 5
        assert all(v != 0.0 for s, v in after[:-1]), "the zero comes from the watchdog, not before"
        assert ticks.col("flexible_arm", "torque")[-1] == 0.0
    finally:
        drv.close()
