"""Analysis jobs: the analysis engine (``analysis.api``) run on stored sessions.

A job analyses one session — live-recorded or imported — in a worker
process (:class:`server.workers.WorkerProcess`, niced): an analysis is
numpy/scipy/numba work with long stretches of Python between the compiled
kernels, and in a thread of the web process it held the GIL the event loop and
the E-stop endpoint need (issue 13). The worker is given plain data — the
store's URL, the session id, the parsed user effects — opens the store itself,
reads the samples, analyses, and stores the result with the session
(``SessionStore.attach_analysis``) when the operator asked. A thread of the web
process per worker hands a job over and waits, holding no GIL; progress comes
back as messages for ``GET /api/analysis/{job}``. A worker that dies fails its
job with a message saying so, and the next job starts a fresh one. The last
few results come back whole and stay in memory so the dashboard's effect
switches (``simulate``) answer in a few tens of milliseconds.

Live sessions store ticks at the loop's own time; the analysis needs the
spec's uniformly sampled record, so the scheduled time t − lateness is used,
and a session with a recording gap is analysed on its longest gap-free span.
"""

from __future__ import annotations

import logging
import queue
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
from server.workers import DEFAULT_NICE, WorkerDied, WorkerProcess, emit, worker_store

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
    worker_pid: int | None = None  # the worker process that runs (ran) it
    started: threading.Event = field(default_factory=threading.Event, repr=False)   # a worker process has it
    ended: threading.Event = field(default_factory=threading.Event, repr=False)     # done or failed

    def view(self, with_result: bool = True) -> dict:
        out = {"id": self.id, "session": self.session_id, "state": self.state, "progress": round(self.progress, 3),
               "message": self.message, "notes": self.notes, "analysis_id": self.analysis_id,
               "stored": self.keep, "worker_pid": self.worker_pid}
        if self.error:
            out["error"] = self.error
        if with_result and self.result is not None:
            out["result"] = self.result
        return out


def analysis_task(store_url: str, session_id: str, keep: bool,
                  user_effects: list) -> tuple[dict, int | None, bytes | None]:
    """In the analysis worker process: analyse one stored session (see the module docstring).

    Returns (the spec §3 JSON, the stored analysis's id or None, the AnalysisResult as
    ``analysis.transfer`` bytes, or None when it cannot be sent). Progress goes to the
    caller as ``(fraction, message)`` messages, the notes as ``{"notes": …}``."""
    from analysis.api import analyze

    store = worker_store(store_url)
    rig, rec, notes = session_record(store, session_id)
    emit({"notes": notes})
    res = analyze(rig, rec, progress=lambda f, m: emit((float(f), str(m))), user_effects=user_effects)
    out = res.to_json()
    out["session"] = session_id
    out["notes"] = notes
    analysis_id = store.attach_analysis(session_id, out) if keep else None
    return out, analysis_id, _sendable(res)


def _sendable(res: Any) -> bytes | None:
    """``res`` as bytes for the web process (``analysis.transfer``); None, and a warning, if it cannot go."""
    from analysis import transfer

    try:
        return transfer.dumps(res)
    except Exception:   # the JSON result still goes; the curves then show the nominal model's context
        log.warning("the analysis result cannot be sent to the web process", exc_info=True)
        return None


class AnalysisJobs:
    """Queue of analysis jobs and the recent results (one worker process by default: analyses are CPU-bound).

    ``_pool``'s threads hand jobs to the worker processes and wait for them (FIFO, ``workers`` at a time).
    ``nice``: niceness of the worker processes.
    """

    def __init__(self, store_getter, workers: int = 1, max_pending: int = MAX_PENDING, nice: int = DEFAULT_NICE):
        self._store = store_getter
        self.max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="analysis")
        self._workers: queue.SimpleQueue[WorkerProcess] = queue.SimpleQueue()
        self._all = [WorkerProcess("analysis", nice, preload=("analysis.api",)) for _ in range(workers)]
        for w in self._all:
            self._workers.put(w)
        self._jobs: dict[str, Job] = {}
        self._results: OrderedDict[str, Any] = OrderedDict()   # session id → AnalysisResult
        self._lock = threading.Lock()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        for w in self._all:
            w.close()

    def _in_worker(self, fn, *args, **kw) -> Any:
        w = self._workers.get()
        try:
            return w.run(fn, *args, **kw)
        finally:
            self._workers.put(w)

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
        job.state, job.message = "running", "reading the session"

        def started(pid: int) -> None:
            job.worker_pid = pid
            job.started.set()

        def message(m: Any) -> None:
            if isinstance(m, dict):
                job.notes = m.get("notes", job.notes)
            else:
                job.progress, job.message = 0.05 + 0.9 * m[0], m[1]

        try:
            store = self._store()
            out, analysis_id, res = self._in_worker(analysis_task, store.url, job.session_id, job.keep,
                                                    list(user_effects), on_start=started, on_message=message)
            job.analysis_id = analysis_id
            if res is not None:
                from analysis import transfer

                self._remember(job.session_id, transfer.loads(res))
            job.result, job.state, job.progress, job.message = out, "done", 1.0, "done"
        except InputError as exc:
            job.state, job.error, job.message = "failed", str(exc), "the session cannot be analysed"
        except WorkerDied as exc:
            log.error("analysis job %s: %s", job.id, exc)
            job.state, job.error, job.message = "failed", f"{exc}; start the analysis again", "the worker died"
        except Exception as exc:  # a bug must surface in the job, not kill the worker
            log.exception("analysis job %s failed", job.id)
            job.state, job.error, job.message = "failed", f"internal error: {exc}", "internal error"
        finally:
            job.finished = time.time()
            job.started.set()
            job.ended.set()

    def _remember(self, session_id: str, res: Any) -> None:
        with self._lock:
            self._results[session_id] = res
            self._results.move_to_end(session_id)
            while len(self._results) > KEEP_RESULTS:
                self._results.popitem(last=False)

    def result_for(self, session_id: str) -> Any:
        """The in-memory analysis of a session (for the effect switches), computing the cheap part if needed.

        The cheap part (the nominal model, no search) stays in this thread: in the worker it would wait
        behind a whole queued analysis."""
        with self._lock:
            res = self._results.get(session_id)
        if res is not None:
            return res
        from analysis.api import analyze_context

        rig, rec, _ = session_record(self._store(), session_id)
        res = analyze_context(rig, rec)
        self._remember(session_id, res)
        return res
