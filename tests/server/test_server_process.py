"""The loop process: spawned, commanded through its pipe, fail-safe when the web process dies."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time

import numpy as np
import pytest

from drivers import telemetry
from plant.rig import dumps_rig, load_rig
from server import ring as rb
from server.loop import STOP_REASONS, SetReference, Stop
from server.process import LoopProcess, LoopSpec
from server.settings import LoopSettings
from server.setpoints import ScheduleReference, plan
from srvhelp import controllers

ARM = load_rig("flexarm-default")
TORQUE = telemetry.index("flexible_arm")["torque"]


def spec(ring, driver="sim", options=None, **kw):
    return LoopSpec("test", dumps_rig(ARM), driver, options or {"seed": 0}, controllers().make_controller("pd", ARM),
                    ring.name, LoopSettings(**kw), setpoint=[0.2])


def wait_event(proc, kind, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.events.poll(0.05):
            k, payload = proc.events.recv()
            if k == kind:
                return payload
    raise AssertionError(f"no {kind!r} event within {timeout} s")


def wait_rows(ring, n, timeout=30.0):
    deadline = time.monotonic() + timeout
    while ring.write_seq < n:
        assert time.monotonic() < deadline, f"only {ring.write_seq} ticks"
        time.sleep(0.01)


def test_runs_commands_and_stops():
    ring = rb.TickRing.create(len(telemetry.names("flexible_arm")), 1 << 14)
    proc = LoopProcess()
    try:
        proc.send(spec(ring))
        started = wait_event(proc, "started")
        assert started["scheduler"]["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
        if not started["scheduler"]["realtime"]:
            assert "not real-time" in started["scheduler"]["warning"]
        wait_rows(ring, 200)
        sched, payload = plan(ARM, {"theta": 0.3}, np.array([0.2]), t0=0.0)
        proc.send(SetReference(ScheduleReference(sched), payload))
        assert wait_event(proc, "applied")["kind"] == "setpoint"
        proc.send(Stop("stopped", "test"))
        stopped = wait_event(proc, "stopped")
        assert stopped["reason"] == "stopped"
        proc.proc.join(10)
        assert proc.proc.exitcode == 0
        assert ring.ints[rb.I_STATE] == rb.STATES.index("stopped")
        last = ring.latest(1)[0]
        assert last[TORQUE] == 0.0
        assert ring.ints[rb.I_CYCLES] == ring.write_seq
    finally:
        proc.close()
        ring.close()
        ring.unlink()


def test_driver_that_cannot_open_reports_failed(channel):
    ring = rb.TickRing.create(len(telemetry.names("flexible_arm")), 1024)
    proc = LoopProcess()
    try:
        proc.send(spec(ring, "canopen", {"channel": channel, "sdo_timeout_s": 0.05, "boot_timeout_s": 0.2}))
        failed = wait_event(proc, "failed")
        assert "no boot-up message" in failed["error"]
        assert ring.ints[rb.I_STATE] == rb.STATES.index("failed")
    finally:
        proc.close()
        ring.close()
        ring.unlink()


def _fake_web(q) -> None:
    """A stand-in web process: starts a loop, reports, then waits to be killed."""
    ring = rb.TickRing.create(len(telemetry.names("flexible_arm")), 1 << 14)
    proc = LoopProcess()
    proc.send(spec(ring))
    wait_event(proc, "started")
    q.put((ring.name, proc.proc.pid))
    time.sleep(600)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line for line in f)
    except FileNotFoundError:
        return True


def test_loop_stops_with_zero_torque_when_the_web_process_is_killed():
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    web = ctx.Process(target=_fake_web, args=(q,))
    web.start()
    try:
        name, loop_pid = q.get(timeout=60)
        ring = rb.TickRing.attach(name)   # our own mapping survives the loop's unlink
        wait_rows(ring, 300)
        os.kill(web.pid, signal.SIGKILL)
        web.join(10)
        deadline = time.monotonic() + 20
        while ring.ints[rb.I_STATE] != rb.STATES.index("stopped"):
            assert time.monotonic() < deadline, "the loop kept running after the web process died"
            time.sleep(0.02)
        assert STOP_REASONS[int(ring.ints[rb.I_REASON])] == "web-process-died"
        assert ring.latest(1)[0][TORQUE] == 0.0
        n = ring.write_seq
        time.sleep(0.1)
        assert ring.write_seq == n
        deadline = time.monotonic() + 10
        while not _gone(loop_pid):
            assert time.monotonic() < deadline, "loop process did not exit"
            time.sleep(0.05)
        with pytest.raises(FileNotFoundError):   # the orphaned segment was unlinked
            rb.TickRing.attach(name)
        ring.close()
    finally:
        if web.is_alive():
            web.kill()
