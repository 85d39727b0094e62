"""Analysis jobs: the analysis engine (``analysis.api``) run on stored sessions.

A job analyses one session — live-recorded or imported — in a worker thread
of the web process (the control loop runs in its own process, so nothing here
can slow it; the compiled kernels release the GIL while they run). Progress
is kept per job for ``GET /api/analysis/{job}``; the result (the spec §3
JSON) is stored with the session (``SessionStore.attach_analysis``). The last
few results stay in memory so the dashboard's effect switches
(``simulate``) answer in a few tens of milliseconds.

Live sessions store ticks at the loop's own time; the analysis needs the
spec's uniformly sampled record, so the scheduled time t − lateness is used,
and a session with a recording gap is analysed on its longest gap-free span.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plant.errors import InputError
from plant.measurement import Record
from plant.rig import loads_rig

log = logging.getLogger(__name__)

TICK_ONLY = ("t", "cycle", "period", "lateness", "t_loop")
KEEP_RESULTS = 4


#: queued + running jobs at most; one more is a 429 (each holds a session's samples while it runs)
MAX_PENDING = 8
#: finished jobs kept for GET /api/analysis/{job} (oldest forgotten first)
KEEP_JOBS = 64


class QueueFull(RuntimeError):
    """The job queue holds MAX_PENDING jobs: try again when one has finished (HTTP 429)."""


class JobNotFound(KeyError):
    def __str__(self) -> str:
        return f"no analysis job {self.args[0]!r}"


def _physics_clock(driver: str | None) -> str:
    """``Driver.physics_clock`` of a session's driver; ``"wall"`` if it is not installed here."""
    try:
        from drivers.registry import driver_class

        return str(getattr(driver_class(str(driver)), "physics_clock", "wall"))
    except Exception:   # a session recorded with a driver this host lacks: judge it by its schedule
        return "wall"


def sample_times(driver: str | None, cols: dict[str, np.ndarray], h: float) -> np.ndarray:
    """When each recorded sample was taken, s (shape (n,)), on the plant's own clock.

    A real rig's sample is taken at its cycle's deadline, ``t − lateness``
    (uniform while the loop keeps time). A simulator's plant moves one period
    ``h`` per cycle, late or not (``drivers.base.Driver.physics_clock``), so its
    time is the cycle count: a loaded machine's late cycles do not break it,
    only lost samples do.
    """
    t = np.asarray(cols["t"], dtype=float)
    if _physics_clock(driver) == "cycles" and "cycle" in cols and len(t):
        cyc = np.asarray(cols["cycle"], dtype=float)
        return t[0] + (cyc - cyc[0]) * h
    return t - cols["lateness"] if "lateness" in cols else t.copy()


def session_record(store: Any, session_id: str) -> tuple[Any, Record, dict]:
    """(rig as run, spec-format record, notes) of a stored session."""
    info = store.get_session(session_id)
    rig = loads_rig(info["rig_toml"], source=f"session {session_id[:8]}")
    names, data = store.read_samples(session_id)
    if data.shape[0] == 0:
        raise InputError(f"session {session_id[:8]} holds no samples")
    col = {n: i for i, n in enumerate(names)}
    h = 1.0 / rig.sampling.rate
    t = sample_times(info.get("driver"), {n: data[:, i] for n, i in col.items()}, h)
    notes: dict[str, Any] = {"samples": int(len(t))}
    dt = np.diff(t)
    breaks = np.flatnonzero(np.abs(dt - h) > 0.01 * h)
    if breaks.size:
        edges = np.concatenate([[0], breaks + 1, [len(t)]])
        k = int(np.argmax(np.diff(edges)))
        a, b = int(edges[k]), int(edges[k + 1])
        notes["span"] = {"from_s": float(t[a]), "to_s": float(t[b - 1]),
                         "reason": f"{breaks.size} gap(s) or timing break(s) in the recording; "
                                   "the longest uniform span is analysed"}
        t, data = t[a:b], data[a:b]
        # snap to the ideal grid (the scheduled times are multiples of h up to rounding)
    t = t[0] + np.arange(len(t)) * h
    cols = {n: np.ascontiguousarray(data[:, i]) for n, i in col.items() if n not in TICK_ONLY}
    cols = {n: v for n, v in cols.items() if np.all(np.isfinite(v))}
    return rig, Record(t, cols, {"session": session_id}), notes


@dataclass
class Job:
    id: str
    session_id: str
    state: str = "queued"          # queued | running | done | failed
    progress: float = 0.0
    message: str = "waiting for a worker"
    created: float = field(default_factory=time.time)
    finished: float | None = None
    result: dict | None = None
    error: str | None = None
    notes: dict = field(default_factory=dict)
    analysis_id: int | None = None
    keep: bool = True              # store the result with the session (operator); False: in memory only

    def view(self, with_result: bool = True) -> dict:
        out = {"id": self.id, "session": self.session_id, "state": self.state, "progress": round(self.progress, 3),
               "message": self.message, "notes": self.notes, "analysis_id": self.analysis_id,
               "stored": self.keep}
        if self.error:
            out["error"] = self.error
        if with_result and self.result is not None:
            out["result"] = self.result
        return out


class AnalysisJobs:
    """Queue of analysis jobs and the recent results (one worker: analyses are CPU-bound)."""

    def __init__(self, store_getter, workers: int = 1, max_pending: int = MAX_PENDING):
        self._store = store_getter
        self.max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="analysis")
        self._jobs: dict[str, Job] = {}
        self._results: OrderedDict[str, Any] = OrderedDict()   # session id → AnalysisResult
        self._lock = threading.Lock()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def start(self, session_id: str, keep: bool = True, user_effects=()) -> Job:
        """Queue an analysis of ``session_id``.

        ``user_effects``: parsed user effects (spec §3.2) fitted beside the library.
        ``keep``: store the result with the session (the operator's analyses). A viewer's
        (``keep=False``) is computed and shown, held in memory with its job only, never
        written to the store: a read-only token cannot grow the database. The same session
        queued twice the same way returns the pending job; more than ``max_pending``
        pending jobs raise QueueFull.
        """
        store = self._store()
        if store is None:
            raise InputError("sessions are not available on this server")
        store.get_session(session_id)  # 404 before anything is queued
        with self._lock:
            pending = [j for j in self._jobs.values() if j.state in ("queued", "running")]
            for j in pending:
                if j.session_id == session_id and j.keep == keep and not user_effects:
                    return j
            if len(pending) >= self.max_pending:
                raise QueueFull(f"{len(pending)} analyses are queued or running (at most {self.max_pending}); "
                                "try again when one has finished")
            job = Job(uuid.uuid4().hex, session_id, keep=keep)
            self._jobs[job.id] = job
            done = [k for k, j in self._jobs.items() if j.state in ("done", "failed")]
            for k in done[:max(0, len(done) - KEEP_JOBS)]:
                del self._jobs[k]
        self._pool.submit(self._run, job, list(user_effects))
        return job

    def get(self, job_id: str) -> Job:
        try:
            return self._jobs[job_id]
        except KeyError:
            raise JobNotFound(job_id) from None

    def _run(self, job: Job, user_effects=()) -> None:
        from analysis.api import analyze

        job.state, job.message = "running", "reading the session"

        def progress(frac: float, msg: str) -> None:
            job.progress, job.message = 0.05 + 0.9 * float(frac), msg

        try:
            store = self._store()
            rig, rec, notes = session_record(store, job.session_id)
            job.notes = notes
            res = analyze(rig, rec, progress=progress, user_effects=user_effects)
            out = res.to_json()
            out["session"] = job.session_id
            out["notes"] = notes
            if job.keep:
                job.analysis_id = store.attach_analysis(job.session_id, out)
            with self._lock:
                self._results[job.session_id] = res
                self._results.move_to_end(job.session_id)
                while len(self._results) > KEEP_RESULTS:
                    self._results.popitem(last=False)
            job.result, job.state, job.progress, job.message = out, "done", 1.0, "done"
        except InputError as exc:
            job.state, job.error, job.message = "failed", str(exc), "the session cannot be analysed"
        except Exception as exc:  # a bug must surface in the job, not kill the worker
            log.exception("analysis job %s failed", job.id)
            job.state, job.error, job.message = "failed", f"internal error: {exc}", "internal error"
        finally:
            job.finished = time.time()

    def result_for(self, session_id: str) -> Any:
        """The in-memory analysis of a session (for the effect switches), computing the cheap part if needed."""
        with self._lock:
            res = self._results.get(session_id)
        if res is not None:
            return res
        from analysis.api import analyze_context

        store = self._store()
        rig, rec, _ = session_record(store, session_id)
        res = analyze_context(rig, rec)
        with self._lock:
            self._results[session_id] = res
            while len(self._results) > KEEP_RESULTS:
                self._results.popitem(last=False)
        return res
