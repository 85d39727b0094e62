"""Downloads: a stored session as the spec's CSV, Parquet, MATLAB .mat or its rig TOML.

Every format is produced as an iterator of byte strings read block by block
from the store, so a 10-minute 1 kHz session streams in memory independent of
its length:

``csv``
    the measurement format of ``shared/spec/rig-and-data.md`` §1–2: ``# key:
    value`` metadata lines, one header row, one row per sample; ``t`` first,
    then the rig's measurement columns in the spec's order, then every other
    tick column (loop timing, data age, setpoints, estimates) as the extra
    columns the spec allows, in a fixed order: ``t_loop`` first, then the
    session's stored channel order (``drivers.telemetry``'s table). For a live session ``t`` is each cycle's scheduled time and
    ``t_loop`` the time it actually ran (see :func:`columns`). ``t`` has 16
    significant digits, other values 10. An extra column that is not finite
    in every sample (no estimator …) is left out and named in ``#
    omitted_columns``, since the format has no missing values.
``parquet``
    one float64 column per channel, a row group per 32 768 samples, snappy; the
    session's metadata, events and rig TOML in the schema metadata (keys
    ``armlab.session``, ``armlab.events``, ``armlab.rig_toml``).
``mat``
    MATLAB 5.0 MAT-file: one n×1 double per channel named after it (names
    that are no MATLAB identifier are mended), ``channels`` (cell of the
    original names), ``meta_json``, ``events_json`` and ``rig_toml`` (char).
    Written into an unlinked temporary file by channel offset, then streamed.
``toml``
    the rig file as it was run.

Parquet and .mat hold the CSV's columns (and any it omits), unrounded. A live session
still recording downloads the samples stored when the download began.
"""

from __future__ import annotations

import io
import json
import os
import queue
import re
import threading
from collections import deque
from typing import Any, Iterator

import numpy as np

from sessions import matfile
from sessions.store import SessionStore

FORMATS = {
    "csv": ("text/csv; charset=utf-8", "csv"),
    "parquet": ("application/vnd.apache.parquet", "parquet"),
    "mat": ("application/x-matlab-data", "mat"),
    "toml": ("application/toml; charset=utf-8", "toml"),
}
CSV_BLOCK_ROWS = 16384
CSV_THREADS = 2
PARQUET_ROW_GROUP = 32768
MAT_BLOCK_ROWS = 16384

ARM_SPEC = ("torque", "theta", "theta_dot")
SCARA_SPEC = ("tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")


class ExportError(ValueError):
    """The session cannot be exported in that format (no rig file, unknown format)."""


def export(store: SessionStore, session_id: str, fmt: str) -> tuple[Iterator[bytes], str, str]:
    """Start a download.

    Returns
    -------
    chunks : iterator of bytes (the file, in order)
    media_type : for Content-Type
    filename : suggested file name
    """
    if fmt not in FORMATS:
        raise ExportError(f"format {fmt!r}: must be one of {', '.join(FORMATS)}")
    info = store.get_session(session_id)
    media, ext = FORMATS[fmt]
    name = _filename(info, ext)
    if fmt == "toml":
        if not info.get("rig_toml"):
            raise ExportError(f"session {session_id} has no rig file")
        return iter([info["rig_toml"].encode()]), media, name
    if fmt == "mat" and int(info["n_samples"]) > matfile.MAX_ROWS:
        raise ExportError(f"{info['n_samples']} samples per channel is beyond what a MAT 5.0 variable "
                          "holds; download parquet")
    gen = {"csv": csv_chunks, "parquet": parquet_chunks, "mat": mat_chunks}[fmt]
    return gen(store, info), media, name


def write_file(store: SessionStore, session_id: str, fmt: str, path: str | os.PathLike) -> str:
    """Write a download to ``path``; returns the suggested file name."""
    chunks, _, name = export(store, session_id, fmt)
    with open(path, "wb") as f:
        for b in chunks:
            f.write(b)
    return name


# --------------------------------------------------------------------------- columns and metadata
def columns(info: dict[str, Any]) -> tuple[list[str], list[int], bool]:
    """Download columns: names, the stored channel behind each, and whether ``t`` is re-gridded.

    Order: ``t``, the spec's columns for the rig kind, ``t_loop`` (live
    sessions), then every other channel in the stored channel order (for a
    live session the ``drivers.telemetry`` table: ``cycle, period, lateness,
    data_age``, then the rig kind's remaining channels), so a new channel
    never moves a required column. A live session's ``t`` is when each cycle actually ran
    (jittered by the loop's lateness), but a measurement file is uniformly
    sampled (spec §1, checked by ``parse_csv``); so downloads carry the
    cycle's scheduled time ``t − lateness`` as ``t`` and the stored time as
    the extra column ``t_loop``. Nothing is lost and the file opens in
    ``armlab analyze``.
    """
    names = list(info["channels"] or [])
    kind = info.get("rig_kind")
    if kind == "scara":
        spec = list(SCARA_SPEC)
    elif kind == "flexible_arm":
        eps = sorted((c for c in names if re.fullmatch(r"eps\d+", c)), key=lambda c: int(c[3:]))
        qs = sorted((c for c in names if re.fullmatch(r"q\d+", c)), key=lambda c: int(c[1:]))
        spec = [*ARM_SPEC, *eps, *qs]
    else:
        spec = []
    first = ["t", *[c for c in spec if c in names]]
    rest = [c for c in names if c not in first]
    regrid = "lateness" in names and "t_loop" not in names
    out = first + (["t_loop"] if regrid else []) + rest
    src = [names.index("t" if regrid and c == "t_loop" else c) for c in out]
    return out, src, regrid


def metadata(info: dict[str, Any], events: list[dict[str, Any]] = ()) -> dict[str, str]:
    """The session's metadata as the CSV's ``# key: value`` lines (JSON for structured values).

    ``events`` (setpoint and gains changes …) go on one ``# events:`` line as
    a JSON list, which :mod:`sessions.importer` restores.
    """
    keys = ("rig", "rig_kind", "rig_digest", "driver", "driver_options", "controller", "gains", "user",
            "software_version", "started_at", "ended_at", "end_reason", "rate_hz", "n_samples")
    out = {"session": info["id"], "session_kind": info["kind"]}
    for k in keys:
        v = info.get(k)
        if v is not None and v != {}:
            out[k] = v if isinstance(v, str) else json.dumps(v)
    if info.get("gaps"):
        out["gaps"] = json.dumps(info["gaps"])
    units = _units(info)
    if units:
        out["units"] = json.dumps(units)
    if info.get("meta"):
        out["meta"] = json.dumps(info["meta"])
    if events:
        out["events"] = json.dumps(list(events))
    return out


def _units(info: dict[str, Any]) -> dict[str, str]:
    from drivers.telemetry import BY_KIND
    table = {c.name: c.unit for c in BY_KIND.get(info.get("rig_kind") or "", ())}
    return {c: table[c] for c in info["channels"] or [] if c in table}


def _filename(info: dict[str, Any], ext: str) -> str:
    rig = re.sub(r"[^A-Za-z0-9_.-]+", "_", info.get("rig") or "session")[:60]
    stamp = (info.get("started_at") or "")[:19].replace(":", "").replace("-", "")
    return f"{rig}-{stamp}-{info['id'][:8]}.{ext}"


def _blocks(store: SessionStore, info: dict[str, Any], rows: int) -> Iterator[np.ndarray]:
    """Blocks in download columns (:func:`columns`), capped at the sample count when the download began.

    Read and decoded on a helper thread one or two blocks ahead (zlib and the
    database driver release the GIL), so reading overlaps formatting; the
    queue of two bounds the memory.
    """
    _, src, regrid = columns(info)
    late = info["channels"].index("lateness") if regrid else None
    n = int(info["n_samples"])
    if n <= 0:
        return

    def produce() -> Iterator[np.ndarray]:
        left = n
        for b in store.iter_blocks(info["id"], rows=rows):
            b = b[:left]
            out = b[:, src]
            if regrid:
                out[:, 0] -= b[:, late]
            left -= len(b)
            yield out
            if left <= 0:
                return

    yield from _prefetch(produce(), depth=2)


def _ordered_map(fn, items: Iterator[Any], workers: int) -> Iterator[Any]:
    """``map(fn, items)`` on ``workers`` threads, results in order, at most ``workers`` in flight."""
    if workers <= 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ThreadPoolExecutor

    pending: deque = deque()
    with ThreadPoolExecutor(workers, thread_name_prefix="export-format") as ex:
        for x in items:
            pending.append(ex.submit(fn, x))
            if len(pending) >= workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def _prefetch(it: Iterator[Any], depth: int) -> Iterator[Any]:
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def run() -> None:
        try:
            for x in it:
                while not stop.is_set():
                    try:
                        q.put(x, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # handed to the consumer, raised there
            q.put(exc)

    th = threading.Thread(target=run, name="export-prefetch", daemon=True)
    th.start()
    try:
        while True:
            x = q.get()
            if x is done:
                return
            if isinstance(x, BaseException):
                raise x
            yield x
    finally:
        stop.set()   # the consumer went away (a closed download): let the reader end


# --------------------------------------------------------------------------- CSV
_P10 = 10.0 ** np.arange(23)   # exact powers of ten


def round_significant(x: np.ndarray, digits: int) -> np.ndarray:
    """Round to ``digits`` significant decimal digits (a new array, any shape).

    The shortest round-trip text of the result has at most ``digits`` digits:
    m / 10**k with m and 10**k exact doubles is the double nearest the decimal
    m·10⁻ᵏ (IEEE division rounds correctly). This is a vectorised
    ``float(f"{x:.{digits}g}")``; the rare values where 10**k is no exact
    double or k < 0 (|x| below ~1e-13 or of ``digits`` integer digits and
    more) take that slow path.
    """
    x = np.asarray(x, dtype=np.float64)
    ax = np.abs(x)
    ok = np.isfinite(x) & (ax > 0)
    np.copyto(ax, 1.0, where=~ok)
    e = np.floor(np.log10(ax, out=ax), out=ax)
    k = (digits - 1) - e.astype(np.int64)
    fast = ok & (k >= 0) & (k <= 22)
    np.clip(k, 0, 22, out=k)
    p = _P10[k]
    r = np.multiply(x, p)
    np.rint(r, out=r)
    r /= p
    out = np.where(fast, r, x)
    rest = ok & ~fast
    if rest.any():
        for i in zip(*np.nonzero(rest)):
            out[i] = float(f"{x[i]:.{digits}g}")
    return out


def csv_chunks(store: SessionStore, info: dict[str, Any]) -> Iterator[bytes]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    names = columns(info)[0]
    # a measurement file has no missing values (parse_csv refuses them): extra
    # columns that are not finite everywhere (no estimator, q before the first
    # strain reading) are left out and named; a required one stays and the
    # importer will point at its line
    keep = _finite_columns(store, info, names)
    omitted = [c for c, k in zip(names, keep) if not k]
    meta = metadata(info, store.events(info["id"]))
    if omitted:
        meta["omitted_columns"] = ", ".join(omitted) + " (values not finite; in the parquet and mat downloads)"
    head = io.StringIO()
    for k, v in meta.items():
        head.write(f"# {k}: {' '.join(str(v).splitlines())}\n")
    head.write(",".join(c for c, k in zip(names, keep) if k) + "\n")
    yield head.getvalue().encode()
    opts = pacsv.WriteOptions(include_header=False)
    sel = np.flatnonzero(keep)
    labels = [f"c{j}" for j in range(len(sel))]

    def text(b: np.ndarray) -> bytes:
        cols = np.ascontiguousarray(b[:, sel].T)   # one row per channel: rounding and Arrow use it in place
        r = round_significant(cols, 10)
        r[0] = round_significant(cols[0], 16)   # as Record.write_csv: sub-µs even for epoch times
        buf = io.BytesIO()
        pacsv.write_csv(pa.Table.from_arrays([pa.array(c) for c in r], names=labels), buf, opts)
        return buf.getvalue()

    # formatting is the cost of a CSV download; numpy and Arrow release the
    # GIL, so two blocks are formatted at once (in order, two in flight)
    yield from _ordered_map(text, _blocks(store, info, CSV_BLOCK_ROWS), workers=CSV_THREADS)


def _finite_columns(store: SessionStore, info: dict[str, Any], names: list[str]) -> list[bool]:
    """Which download columns to keep in the CSV: the spec's always, others when finite throughout.

    The store keeps the list of channels that hold a non-finite value
    (``nonfinite``) as it writes; only a session without it (written by an
    older version) needs a pass over the samples.
    """
    required = {"t", *ARM_SPEC, *SCARA_SPEC} | {c for c in names if re.fullmatch(r"eps\d+", c)}
    stored = list(info["channels"] or [])
    if info.get("nonfinite") is not None:
        bad = set(info["nonfinite"])
        finite = [stored[i] not in bad for i in columns(info)[1]]
    else:
        acc = np.ones(len(names), bool)
        for b in _blocks(store, info, CSV_BLOCK_ROWS):
            acc &= np.isfinite(b).all(axis=0)
        finite = acc.tolist()
    return [bool(f) or c in required for c, f in zip(names, finite)]


# --------------------------------------------------------------------------- Parquet
class _Spool(io.RawIOBase):
    """A write-only sink whose bytes are taken out as they come (for a streaming ParquetWriter)."""

    def __init__(self):
        super().__init__()
        self._parts: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self._parts.append(bytes(b))
        self._pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self._pos

    def take(self) -> bytes:
        out, self._parts = b"".join(self._parts), []
        return out


def parquet_chunks(store: SessionStore, info: dict[str, Any]) -> Iterator[bytes]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = columns(info)[0]
    meta = {"armlab.session": json.dumps({k: v for k, v in info.items() if k != "rig_toml"}),
            "armlab.events": json.dumps(store.events(info["id"])),
            "armlab.rig_toml": info.get("rig_toml") or ""}
    schema = pa.schema([(n, pa.float64()) for n in names], metadata=meta)
    sink = _Spool()
    # snappy without dictionaries: 0.89 of the raw size at ~10x the speed of
    # zstd+dictionary (0.62), and every Parquet reader (MATLAB's too) knows it
    with pq.ParquetWriter(sink, schema, compression="snappy", use_dictionary=False) as w:
        for b in _blocks(store, info, PARQUET_ROW_GROUP):
            w.write_table(pa.Table.from_arrays([pa.array(b[:, j]) for j in range(b.shape[1])], schema=schema))
            yield sink.take()
    yield sink.take()


# --------------------------------------------------------------------------- MAT v5
def mat_chunks(store: SessionStore, info: dict[str, Any]) -> Iterator[bytes]:
    names = columns(info)[0]
    extras = (matfile.cellstr("channels", names)
              + matfile.char("meta_json", json.dumps({k: v for k, v in info.items() if k != "rig_toml"}))
              + matfile.char("events_json", json.dumps(store.events(info["id"])))
              + matfile.char("rig_toml", info.get("rig_toml") or ""))
    variables = matfile.variable_names(names, reserved={"channels", "meta_json", "events_json", "rig_toml"})
    yield from matfile.stream_columns(variables, int(info["n_samples"]), _blocks(store, info, MAT_BLOCK_ROWS),
                                      extras)
