"""Running a guided programme: timed setpoints, then stop, then analyse.

The runner is an asyncio task of the web process: it sends each setpoint
through the experiment manager at its time (the loop applies it between two
cycles, as any operator's setpoint), stops the run when the programme ends
and queues an analysis job on the recorded session. Timing to a few ms is
plenty: the programme shapes the excitation, the loop keeps the time.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

log = logging.getLogger(__name__)


class ProgrammeRun:
    def __init__(self, exp: Any, programme: Any):
        self.exp, self.programme = exp, programme
        self.state = "running"        # running | analysing | done | failed | stopped
        self.step = 0
        self.started = time.monotonic()
        self.job_id: str | None = None
        self.error: str | None = None
        self.task: asyncio.Task | None = None

    def view(self) -> dict[str, Any]:
        elapsed = time.monotonic() - self.started
        return {"experiment": self.exp.id, "programme": self.programme.to_json(), "state": self.state,
                "steps_sent": self.step, "elapsed_s": round(elapsed, 2),
                "progress": round(min(1.0, elapsed / self.programme.duration), 3),
                "analysis_job": self.job_id, "session": getattr(self.exp, "session_id", None), "error": self.error}


async def run_programme(run: ProgrammeRun, manager: Any, jobs: Any) -> None:
    p, exp = run.programme, run.exp
    try:
        for i, step in enumerate(p.steps):
            delay = run.started + step.t - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            if not exp.running:
                run.state = "stopped"
                return
            body = dict(step.setpoint)
            if step.duration is not None:
                body["duration"] = step.duration
            await manager.set_setpoint(exp, body)
            run.step = i + 1
        delay = run.started + p.duration - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        if not exp.running:
            run.state = "stopped"
            return
        await manager.stop(exp, "stopped", f"guided programme {p.id!r} finished")
        await manager.wait_ended(exp, timeout=10.0)
        if jobs is not None and exp.session_id:
            for _ in range(100):   # the recording closes in its own thread
                try:
                    info = await asyncio.to_thread(manager_store(manager, jobs).get_session, exp.session_id)
                    if info.get("end_reason"):
                        break
                except Exception:
                    pass
                await asyncio.sleep(0.05)
            run.job_id = (await asyncio.to_thread(jobs.start, exp.session_id)).id   # reads the store
            run.state = "analysing"
        else:
            run.state = "done"
    except Exception as exc:
        log.exception("guided programme on %s failed", exp.id)
        run.state, run.error = "failed", str(exc)


def manager_store(manager: Any, jobs: Any) -> Any:
    return jobs._store()
