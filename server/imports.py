"""Session imports in a worker process (issue 13).

``POST /api/sessions/import`` (``sessions.api``) reads the upload in the web
process; the rest — decoding, the CSV parse, the checks against the rig, the
chunk encoding and the store's one transaction (``sessions.importer``) — is
Python-heavy work that in a thread held the GIL the event loop needs. Here it
runs in a niced worker process (:class:`server.workers.RequestWorker`) given
the bytes and the store's URL. Imports take turns; more than ``MAX_WAITING``
at once is a 429. A worker that dies mid-import stores nothing (one
transaction) and the request gets a 503 saying so.
"""

from __future__ import annotations

from typing import Any

from server.workers import DEFAULT_NICE, RequestWorker, worker_store

#: imports running or waiting for the worker; one more is a 429
MAX_WAITING = 4


def import_task(store_url: str, rig_text: bytes | str, csv_text: bytes | str, kw: dict[str, Any]) -> str:
    """In the import worker: ``sessions.importer.import_measurement`` on the store at ``store_url``."""
    import sqlalchemy as sa

    from sessions.importer import import_measurement

    try:
        return import_measurement(worker_store(store_url), rig_text, csv_text, **kw)
    except sa.exc.SQLAlchemyError as exc:   # its driver's fields need not pickle: the caller needs the kind
        raise sa.exc.SQLAlchemyError(f"{type(exc).__name__}: {exc}") from None


class ImportWorker:
    """``import_measurement``'s stand-in for ``sessions.api.make_router(importer=…)``: the same call, in a worker."""

    def __init__(self, nice: int = DEFAULT_NICE, max_waiting: int = MAX_WAITING):
        self.requests = RequestWorker("import", nice, ("sessions.importer",), max_waiting,
                                      lost="nothing was imported")

    def __call__(self, store: Any, rig_text: bytes | str, csv_text: bytes | str, **kw: Any) -> str:
        return self.requests.run(import_task, store.url, rig_text, csv_text, kw)

    def close(self) -> None:
        self.requests.close()
