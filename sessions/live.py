"""Recording live experiments: the tick consumer the server attaches to every experiment.

The server's experiment manager feeds *tick consumers* from the ring
(``on_rows(rows, first_seq, dropped)``, ``on_event(t, kind, payload)``,
``on_end(reason, detail)``; see ``server/experiments.py``) and builds one per
experiment with a factory. :func:`recording_factory` is that factory: it
creates the session from what the experiment knows (rig as run, driver,
controller and gains, user, start) and records every tick through a
:class:`~sessions.recorder.Recorder`.

The experiment is read by attribute (``id``, ``rig_name``, ``rig``,
``driver``, ``driver_options``, ``controller_name``, ``controller``,
``user``, ``started_at``, ``channels``, ``rate_hz``); ``sessions`` never
imports ``server``. Ring overruns need no special handling: the recorder sees
the jump in the ``cycle`` column and records the gap.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable

import numpy as np

from sessions.recorder import Recorder
from sessions.store import SessionStore

log = logging.getLogger(__name__)


class RecordingConsumer:
    """Records one experiment into one session (a tick consumer)."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self.session_id = recorder.session_id
        self._closer: threading.Thread | None = None

    def on_rows(self, rows: np.ndarray, first_seq: int, dropped: int) -> None:
        self.recorder.append(rows)

    def on_event(self, t: float | None, kind: str, payload: Any) -> None:
        self.recorder.event(t, kind, payload)

    def on_end(self, reason: str, detail: str) -> None:
        # closing waits for the last commit: off the event loop, in a non-daemon
        # thread so the interpreter finishes it before exiting
        if self._closer is None:
            self._closer = threading.Thread(target=self._close, args=(reason, detail),
                                            name=f"close-{self.session_id[:8]}")
            self._closer.start()

    def _close(self, reason: str, detail: str) -> None:
        try:
            if detail:
                self.recorder.event(None, "end-detail", {"reason": reason, "detail": detail})
            self.recorder.close(reason)
        except Exception:
            log.exception("session %s: closing failed (it will be marked crashed at the next start)",
                          self.session_id)

    def join(self, timeout: float | None = None) -> None:
        """Wait until the session is closed (tests, shutdown)."""
        if self._closer is not None:
            self._closer.join(timeout)


def session_meta(exp: Any, software_version: str | None = None) -> dict[str, Any]:
    """The session's metadata from an experiment object (see the module docstring)."""
    from plant.rig import dumps_rig, rig_digest

    if software_version is None:
        from armlab import __version__ as software_version
    gains = None
    try:
        gains = exp.controller.gains()
    except Exception:   # a controller without gains() is still recorded
        log.debug("experiment %s: controller has no gains()", getattr(exp, "id", "?"))
    user = getattr(exp, "user", None)
    return {
        "kind": "live", "rig": exp.rig_name, "rig_kind": exp.rig.kind, "rig_toml": dumps_rig(exp.rig),
        "rig_digest": rig_digest(exp.rig), "driver": exp.driver, "driver_options": exp.driver_options,
        "controller": exp.controller_name, "gains": gains,
        "user": user if isinstance(user, str) else getattr(user, "role", None),
        "software_version": software_version, "started_at": exp.started_at,
        "channels": list(exp.channels), "rate_hz": float(exp.rate_hz), "experiment": exp.id,
    }


def recording_factory(store: SessionStore, *, software_version: str | None = None,
                      **recorder_options: Any) -> Callable[[Any], RecordingConsumer]:
    """A consumer factory for ``ExperimentManager.consumer_factories``.

    Each call creates a session, starts its recorder, sets
    ``exp.session_id`` and returns the consumer. ``recorder_options`` go to
    :class:`~sessions.recorder.Recorder` (``chunk_seconds``, ``max_queue_chunks`` …).
    """
    def factory(exp: Any) -> RecordingConsumer:
        sid = store.create_session(session_meta(exp, software_version))
        rec = Recorder(store, sid, list(exp.channels), rate_hz=float(exp.rate_hz), **recorder_options).start()
        try:
            exp.session_id = sid
        except AttributeError:
            pass
        return RecordingConsumer(rec)

    return factory
