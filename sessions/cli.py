"""``armlab sessions list|export|import``: the session store from the shell.

The store is the server's: ``--database-url`` or ``ARMLAB_DATABASE_URL``
(PostgreSQL), else the SQLite file ``armlab.db`` in ``--data-dir`` or
``ARMLAB_DATA_DIR`` (default ``var``, as ``armlab serve``). Heavy imports
happen inside the commands.
"""

from __future__ import annotations

import argparse
import os

FORMATS = ("csv", "parquet", "mat", "toml")


def register(sub: argparse._SubParsersAction) -> None:
    # allow_abbrev=False: else the sub-command's --data reads as an abbreviation of --data-dir
    p = sub.add_parser("sessions", help="list, export and import recorded sessions", allow_abbrev=False,
                       description="Recorded and imported sessions in the dashboard's store.")
    p.add_argument("--data-dir", default=None, help="data folder (default: $ARMLAB_DATA_DIR or ./var)")
    p.add_argument("--database-url", default=None,
                   help="SQLAlchemy URL, e.g. postgresql://user@host/db (default: $ARMLAB_DATABASE_URL, "
                        "else SQLite in the data folder)")
    ss = p.add_subparsers(dest="sessions_command", metavar="ACTION", required=True)

    ls = ss.add_parser("list", help="sessions, newest first")
    ls.add_argument("--rig", help="only this rig (name)")
    ls.add_argument("--kind", choices=("live", "imported", "replay"))
    ls.add_argument("--since", help="started at or after (ISO 8601 date/time, UTC if no zone)")
    ls.add_argument("--until", help="started before (ISO 8601)")
    ls.add_argument("--limit", type=int, default=50)
    ls.add_argument("--offset", type=int, default=0)
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    ls.set_defaults(func=_store_errors(run_list))

    ex = ss.add_parser("export", help="write a session as CSV (spec format), Parquet, MAT or its rig TOML")
    ex.add_argument("id", help="session id (or a unique prefix)")
    ex.add_argument("--format", choices=FORMATS, default="csv")
    ex.add_argument("--out", help="output file (default: the suggested name in the current folder; '-' stdout)")
    ex.set_defaults(func=_store_errors(run_export))

    im = ss.add_parser("import", help="import a rig TOML and a measurement CSV as a session")
    im.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    im.add_argument("--data", required=True, help="measurement CSV (spec format)")
    im.add_argument("--user", default=None, help="who is importing (stored with the session)")
    im.set_defaults(func=_store_errors(run_import))


def _store(args: argparse.Namespace):
    from sessions.store import SessionStore, StoreUnavailable

    import sqlalchemy as sa

    from plant.errors import InputError

    url, name, data_dir = _where(args)
    try:
        return SessionStore.from_url(url, data_dir)
    except (sa.exc.ArgumentError, sa.exc.NoSuchModuleError, ImportError) as exc:
        raise InputError(f"{name} = {_shown(url)!r}: not a usable SQLAlchemy URL ({exc}); give e.g. "
                         "postgresql+psycopg://user@host:5432/armlab, or leave it unset for SQLite in the "
                         "data folder") from None
    except StoreUnavailable as exc:   # the store's one-line reason (an unreachable database, missing tables)
        raise _unavailable(args, exc.reason) from None
    except sa.exc.SQLAlchemyError as exc:
        first = (str(getattr(exc, "orig", None) or exc).strip().splitlines() or [""])[0]
        raise _unavailable(args, first) from None
    except OSError as exc:
        raise InputError(f"--data-dir / ARMLAB_DATA_DIR = {data_dir!r}: {exc.strerror or exc}") from None


def _where(args: argparse.Namespace) -> tuple[str | None, str, str]:
    """The database URL, the name it was given under, and the data folder."""
    url = args.database_url or os.environ.get("ARMLAB_DATABASE_URL") or None
    name = "--database-url" if args.database_url else "ARMLAB_DATABASE_URL"
    return url, name, args.data_dir or os.environ.get("ARMLAB_DATA_DIR") or "var"


def _unavailable(args: argparse.Namespace, why: str):
    """The one-line error for a store that cannot be opened or was lost (password hidden)."""
    from plant.errors import InputError

    url, name, data_dir = _where(args)
    where = f"{name} = {_shown(url)!r}" if url else f"the SQLite store in {data_dir}"
    return InputError(f"{where}: cannot open the session store ({why}); check that the database "
                      "is running and reachable, and the URL's user, host, port and database")


def _store_errors(run):
    """A command whose store becomes unavailable after it was opened fails with the same one line."""
    import functools

    @functools.wraps(run)
    def guarded(args: argparse.Namespace) -> int:
        from sessions.store import StoreUnavailable

        try:
            return run(args)
        except StoreUnavailable as exc:
            raise _unavailable(args, exc.reason) from None

    return guarded


def _shown(url: str | None) -> str | None:
    """The URL with its password hidden."""
    import sqlalchemy as sa

    try:
        return sa.engine.make_url(url).render_as_string(hide_password=True) if url else url
    except Exception:   # unparseable: shown as given
        return url


def _resolve(store, prefix: str) -> str:
    from plant.errors import InputError
    from sessions.store import SessionNotFound

    try:
        return store.get_session(prefix)["id"]
    except SessionNotFound:
        pass
    ids = store.find_ids(prefix)
    if len(ids) == 1:
        return ids[0]
    if not ids:
        raise InputError(f"no session {prefix!r}")
    raise InputError(f"{prefix!r} matches {len(ids)} sessions; give more of the id")


def run_list(args: argparse.Namespace) -> int:
    import json

    from plant.errors import InputError

    store = _store(args)
    try:
        items, total = store.list_sessions(rig=args.rig, kind=args.kind, since=args.since, until=args.until,
                                           limit=args.limit, offset=args.offset)
    except ValueError as exc:   # --since/--until that are no ISO dates
        raise InputError(str(exc)) from None
    if args.json:
        print(json.dumps({"items": items, "total": total}))
        return 0
    print(f"{'id':32}  {'kind':8}  {'rig':20}  {'started (UTC)':19}  {'s':>8}  {'samples':>9}  end")
    for s in items:
        print(f"{s['id']:32}  {s['kind']:8}  {(s['rig'] or '-')[:20]:20}  {s['started_at'][:19]:19}  "
              f"{s['duration']:8.1f}  {s['n_samples']:9d}  {s['end_reason'] or 'recording'}")
    print(f"{len(items)} of {total}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    import sys

    from plant.errors import InputError
    from sessions import export

    store = _store(args)
    sid = _resolve(store, args.id)
    try:
        chunks, _, name = export.export(store, sid, args.format)
    except export.ExportError as exc:
        raise InputError(str(exc)) from None
    out = args.out or name
    if out == "-":
        for b in chunks:
            sys.stdout.buffer.write(b)
        return 0
    with open(out, "wb") as f:
        for b in chunks:
            f.write(b)
    print(out, file=sys.stderr)
    return 0


def run_import(args: argparse.Namespace) -> int:
    from pathlib import Path

    from plant.rig import builtin_rig_names, builtin_rig_path
    from sessions.importer import import_measurement, read_bounded

    rig_path = Path(args.rig)
    if not rig_path.exists() and args.rig in builtin_rig_names():
        rig_path = builtin_rig_path(args.rig)
    rig_bytes = read_bounded(rig_path, "rig")     # RigError / MeasurementError: one line, exit 2
    csv_bytes = read_bounded(args.data, "measurement")
    store = _store(args)
    sid = import_measurement(store, rig_bytes, csv_bytes, user=args.user, rig_source=str(rig_path),
                             csv_source=args.data)
    print(sid)
    return 0
