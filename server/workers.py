"""Worker processes for the web process's CPU-bound work (issue 13: nothing heavy beside the event loop).

The web process's asyncio loop and the E-stop endpoint's thread share one GIL
with every thread of the process. An analysis, an identification or an
import parse is numpy/scipy/numba work with long stretches of Python in
between, so in a thread it keeps taking the GIL from the loop (measured:
event-loop lag p99 233 ms, max 755 ms; README, "Web process under load").
In a process of its own it shares only the CPU, and a niced one yields that
too.

:class:`WorkerProcess` is one spawned process (``spawn``: no fork of a
threaded server) that runs one task at a time: a module-level function,
pickled by reference, called with plain data (ids, URLs, bytes, numbers),
never live objects of the web process. While it runs, the task may send
interim messages with :func:`emit` (progress); its return value or its
exception comes back to the caller. The caller's thread blocks on the pipe
and the process's sentinel, holding no GIL, so a worker that dies (killed,
out of memory, a crash in compiled code) is noticed at once and raised as
:class:`WorkerDied` naming its pid and exit status; the next task starts a
fresh process.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import pickle
import signal
import threading
import traceback
from multiprocessing.connection import Connection, wait
from typing import Any, Callable

log = logging.getLogger(__name__)

#: niceness added to a worker process: the web process and the control loop win the CPU
DEFAULT_NICE = 10

_conn: Connection | None = None   # in a worker process: its end of the pipe (for emit)
_send = threading.Lock()           # a task's own threads may emit too: one message at a time on the pipe


class WorkerDied(RuntimeError):
    """The worker process ended while it held a task (the task's result is lost)."""


def emit(payload: Any) -> None:
    """From a task in a worker process: send ``payload`` (plain data) to the caller's ``on_message``.

    Outside a worker process (a task called directly) it does nothing."""
    if _conn is not None:
        with _send:
            _conn.send(("message", payload))


_stores: dict[str, Any] = {}   # in a worker process: one session store per URL, opened (and migrated) once


def worker_store(url: str) -> Any:
    """From a task: the session store at ``url`` (``SessionStore.url``), opened once per worker process."""
    store = _stores.get(url)
    if store is None:
        from sessions.store import SessionStore

        store = _stores[url] = SessionStore.from_url(url)
    return store


def exit_status(code: int | None) -> str:
    """``exit code 1`` / ``killed by SIGKILL`` for a process's ``exitcode``."""
    if code is None:
        return "exit status unknown"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _rebuild(cls: type, args: tuple, attrs: dict) -> BaseException:
    exc = cls.__new__(cls, *args)   # not __init__: its signature may differ from args (plant.errors.RigError)
    exc.args = args
    exc.__dict__.update(attrs)
    return exc


class _Carried:
    """An exception on its way to the caller: its type, args and attributes, whatever its ``__init__`` takes."""

    def __init__(self, exc: BaseException):
        self.exc = exc

    def __reduce__(self):
        return _rebuild, (type(self.exc), self.exc.args, dict(self.exc.__dict__))


def _portable(exc: BaseException) -> Any:
    """``exc`` ready for the pipe: type, message and fields kept (a 422 names its key or line in the
    caller too), or a RuntimeError with its text when they do not pickle."""
    try:
        pickle.loads(pickle.dumps(_Carried(exc)))
        return _Carried(exc)
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _main(conn: Connection, nice: int, preload: tuple[str, ...]) -> None:
    """The worker process: lower its priority, import what its tasks need, then run tasks until told to stop."""
    global _conn
    _conn = conn
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the server's to handle; it closes its workers
    try:
        os.nice(nice)
    except OSError:   # a platform without nice: the worker still runs, at the web process's priority
        pass
    import importlib

    for name in preload:   # before the first task, so its caller waits for the work, not the imports
        importlib.import_module(name)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        fn, args = task
        try:
            out = ("result", fn(*args))
        except BaseException as exc:   # the caller decides what a task's failure means
            out = ("error", (_portable(exc), traceback.format_exc()))
        with _send:
            try:
                conn.send(out)
            except (pickle.PicklingError, TypeError, AttributeError) as exc:   # an unpicklable result
                conn.send(("error", (RuntimeError(f"the task's result cannot be sent back: {exc}"), "")))


class WorkerProcess:
    """One worker process, started on first use and again after it died (see the module docstring).

    Parameters
    ----------
    name : what the process does, for its process name and messages ("analysis")
    nice : niceness added to the process (0–19; :data:`DEFAULT_NICE`)
    preload : modules the process imports when it starts
    """

    def __init__(self, name: str, nice: int = DEFAULT_NICE, preload: tuple[str, ...] = ()):
        self.name, self.nice, self.preload = name, int(nice), tuple(preload)
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Connection | None = None
        self._busy = threading.Lock()      # one task at a time
        self._closed = False

    @property
    def pid(self) -> int | None:
        """The current process's pid (None before the first task or after it died)."""
        p = self._proc
        return p.pid if p is not None else None

    def _ensure(self) -> None:
        if self._closed:
            raise WorkerDied(f"the {self.name} worker is closed (the server is shutting down)")
        if self._proc is not None and self._proc.is_alive():
            return
        self._reap()
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_main, args=(child, self.nice, self.preload),
                                 name=f"armlab-{self.name}", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def _reap(self) -> int | None:
        p, c = self._proc, self._conn
        self._proc = self._conn = None
        if c is not None:
            c.close()
        if p is None:
            return None
        p.join(5.0)
        if p.is_alive():
            p.kill()
            p.join()
        return p.exitcode

    def run(self, fn: Callable[..., Any], *args: Any, on_start: Callable[[int], None] | None = None,
            on_message: Callable[[Any], None] | None = None) -> Any:
        """``fn(*args)`` in the worker process; block this thread until it returns, then return its value.

        ``on_start(pid)`` is called once the process is up, ``on_message(payload)`` for each
        :func:`emit` of the task (both in this thread). The task's exception is raised here
        (its type kept when it pickles). Raises :class:`WorkerDied` if the process ends first.
        """
        with self._busy:
            self._ensure()
            pid, proc, conn = self._proc.pid, self._proc, self._conn
            if on_start is not None:
                on_start(pid)
            try:
                conn.send((fn, args))
            except OSError:   # it died before the task reached it: the wait below says how
                pass
            reply = self._wait(conn, proc, on_message)
            if reply is None:
                code = self._reap()
                raise WorkerDied(f"the {self.name} worker process (pid {pid}) ended while running the task "
                                 f"({exit_status(code)})" + ("; the server is shutting down" if self._closed else ""))
            kind, payload = reply
            if kind == "result":
                return payload
            exc, tb = payload
            if tb:   # the worker's traceback, for whoever logs the exception here
                exc.add_note(f"in the {self.name} worker process (pid {pid}):\n{tb}")
            raise exc

    @staticmethod
    def _wait(conn: Connection, proc: Any, on_message: Callable[[Any], None] | None) -> tuple[str, Any] | None:
        """The task's reply (``("result", value)`` or ``("error", (exc, traceback))``), None if the process ended."""
        try:
            while True:
                # the pipe before the sentinel: a reply sent just before the process ended still counts
                ready = wait([conn, proc.sentinel])
                if conn not in ready and not conn.poll():
                    return None
                kind, payload = conn.recv()
                if kind != "message":
                    return kind, payload
                if on_message is not None:
                    on_message(payload)
        except (EOFError, OSError):   # the pipe broke: the process is gone or going
            return None

    def close(self, timeout: float = 5.0) -> None:
        """Stop the process (idempotent). A task still running is cut short: its caller gets WorkerDied."""
        self._closed = True
        p, c = self._proc, self._conn
        if p is None:
            return
        if self._busy.acquire(blocking=False):   # idle: ask it to stop
            try:
                if c is not None:
                    try:
                        c.send(None)
                    except OSError:
                        pass
                p.join(timeout)
            finally:
                self._busy.release()
        if p.is_alive():
            p.kill()   # a running task: its caller's wait() sees the sentinel and raises WorkerDied
            p.join(timeout)
        if self._busy.acquire(blocking=False):
            try:
                self._reap()
            finally:
                self._busy.release()


class RequestWorker:
    """A :class:`WorkerProcess` for a request that waits for its answer (an import, an identification).

    Requests take turns; more than ``max_waiting`` running or waiting is an HTTP 429, and a worker
    that dies mid-request an HTTP 503 naming what was lost (``lost``: "nothing was imported").
    """

    def __init__(self, name: str, nice: int = DEFAULT_NICE, preload: tuple[str, ...] = (), max_waiting: int = 4,
                 lost: str = "the request was lost"):
        self.worker = WorkerProcess(name, nice, preload)
        self.max_waiting, self.lost = int(max_waiting), lost
        self._waiting = 0
        self._lock = threading.Lock()

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the worker (see :meth:`WorkerProcess.run`), or HTTPException 429 / 503."""
        from fastapi import HTTPException

        with self._lock:
            if self._waiting >= self.max_waiting:
                raise HTTPException(429, f"{self._waiting} {self.worker.name} requests are running or waiting "
                                         f"(at most {self.max_waiting}); try again when one has finished",
                                    headers={"Retry-After": "5"})
            self._waiting += 1
        try:
            return self.worker.run(fn, *args)
        except WorkerDied as exc:
            raise HTTPException(503, f"{exc}; {self.lost} (try again)") from None
        finally:
            with self._lock:
                self._waiting -= 1

    def close(self) -> None:
        self.worker.close()
