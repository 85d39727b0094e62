"""Every experiment is a session: the tick consumer that records it.

Opens a session with the experiment's metadata (rig file as run, driver and
options, controller and gains, user, software version), feeds every tick to a
``sessions.recorder.Recorder`` (whose ``append`` never blocks), logs setpoint
and gains changes as timed events and closes the session with the end reason.
Closing waits for the writer thread, so it runs off the event loop.

The recording is a ``threaded`` consumer: it drains the tick ring on its own
thread (:class:`server.experiments.RingDrain`, its own ring reader), so a
stalled event loop or a slow viewer costs it nothing as long as the ring
(``loop.ring_seconds``) holds the stall. ``Recorder.append`` is only ever
called from that thread; ``Recorder.event`` (setpoint and gains changes, from
the event loop) is thread-safe. Ticks that the ring overwrote before this
thread read them show up as a jump in the cycle column, which the recorder
stores as a gap with reason ``source``. The recorder may hold up to
``loop.ring_seconds`` of chunks for its writer (``max_queue_chunks``), so
storage that falls behind for that long (a loaded machine: the GIL and the
disk shared with a busy web process) costs no sample either.
"""

from __future__ import annotations

import logging
import math
import threading
import uuid
from typing import Any

import numpy as np

from armlab import __version__
from plant.rig import dumps_rig, rig_digest
from sessions.store import StoreUnavailable

log = logging.getLogger(__name__)


def session_meta(exp: Any) -> dict[str, Any]:
    from server.experiments import jsonable

    try:
        gains = jsonable(exp.controller.gains())
    except Exception:
        gains = None
    return {"rig": exp.rig_name, "rig_toml": dumps_rig(exp.rig), "rig_digest": rig_digest(exp.rig), "kind": "live",
            "driver": exp.driver, "driver_options": exp.driver_options, "controller": exp.controller_name,
            "gains": gains, "user": exp.user, "software_version": __version__, "started_at": exp.started_at,
            "experiment_id": exp.id}


class Recordings:
    """The consumer factory: records each new experiment in ``store``; :meth:`join` waits
    for sessions still being closed (call it before closing the store)."""

    def __init__(self, store: Any, buffer_seconds: float = 32.0):
        self.store = store
        self.buffer_seconds = float(buffer_seconds)
        self._closing: set[threading.Thread] = set()

    def __call__(self, exp: Any) -> "SessionRecording":
        return SessionRecording(self, exp)

    def join(self, timeout: float = 30.0) -> None:
        for t in list(self._closing):
            t.join(timeout)


class SessionRecording:
    """Tick consumer: one experiment → one recorded session (fed on its own thread)."""

    threaded = True          # server.experiments.RingDrain feeds it, not the event loop
    drain_interval_s = 0.05

    def __init__(self, owner: Recordings, exp: Any):
        from sessions.recorder import Recorder

        self.owner = owner
        store = self.store = owner.store
        meta = session_meta(exp)
        try:
            self.session_id, pending = store.create_session(meta), None
        except StoreUnavailable:   # the database is away: the recorder creates the session from its spool later
            self.session_id, pending = uuid.uuid4().hex, meta
            log.warning("experiment %s: the session store is unavailable; recording %s into the spool",
                        exp.id, self.session_id)
        exp.session_id = self.session_id
        # chunks in flight to the writer: as many seconds as the ring holds, so storage that falls behind
        # for as long as the ring would survive (a loaded machine, a stalled web process) loses nothing
        chunk_s = 0.1
        budget = max(8, int(math.ceil(owner.buffer_seconds / chunk_s)))
        self.recorder = Recorder(store, self.session_id, list(exp.channels), chunk_seconds=chunk_s,
                                 rate_hz=exp.rate_hz, max_queue_chunks=budget, meta=pending).start()

    def on_rows(self, rows: np.ndarray, first_seq: int, dropped: int) -> None:
        if len(rows):
            self.recorder.append(rows)

    def view(self) -> dict[str, Any]:
        """What the recording has taken and lost so far, in samples (for GET /api/status)."""
        st = self.recorder.stats
        return {"session_id": self.session_id, "appended": st.appended, "written": st.written,
                "lost": st.dropped + st.missing_upstream, "gaps": st.gaps, "queued_chunks": st.queued_chunks,
                "write_errors": st.write_errors}

    def on_event(self, t: float | None, kind: str, payload: Any) -> None:
        from server.experiments import jsonable

        self.recorder.event(t, kind, jsonable(payload))

    def on_end(self, reason: str, detail: str) -> None:
        def close() -> None:
            try:
                self.recorder.close(reason)
            except Exception:
                log.exception("session %s: closing the recording failed", self.session_id)

        t = threading.Thread(target=close, name=f"close-{self.session_id[:8]}", daemon=True)
        self.owner._closing.add(t)
        t.start()
