"""Measurement files: the spec's CSV format (shared/spec/rig-and-data.md §1–2).

Comma-separated, one header row, one row per sample, uniformly sampled, SI
units. Lines starting with ``#`` before the header are comments; those of the
form ``# key: value`` are kept as metadata. Extra columns are allowed and kept.

Errors name the line (1-based, as an editor shows it) and the column.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterable, Mapping

import numpy as np

from plant.errors import MeasurementError

ARM_REQUIRED = ("t", "torque", "theta", "theta_dot", "eps1")
SCARA_REQUIRED = ("t", "tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")
UNIFORM_TOLERANCE = 0.01  # of the period: sample-to-sample spacing may vary this much


@dataclass(frozen=True, eq=False)
class Record:
    """A uniformly sampled measurement.

    Attributes
    ----------
    t : (n,) time, s, strictly increasing
    columns : name → (n,) array, in file order (``t`` excluded)
    meta : ``# key: value`` comment lines
    """

    t: np.ndarray
    columns: Mapping[str, np.ndarray]
    meta: Mapping[str, str] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name == "t" or name in self.columns

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def period(self) -> float:
        """Sample time, s (median spacing)."""
        return float(np.median(np.diff(self.t))) if self.n > 1 else float("nan")

    @property
    def rate(self) -> float:
        return 1.0 / self.period

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.n else 0.0

    @property
    def kind(self) -> str | None:
        """"flexible_arm" or "scara" from the columns, or None."""
        if all(c in self for c in SCARA_REQUIRED):
            return "scara"
        if all(c in self for c in ARM_REQUIRED):
            return "flexible_arm"
        return None

    def strain_columns(self) -> list[str]:
        """eps1, eps2, … present, in order."""
        out, k = [], 1
        while f"eps{k}" in self.columns:
            out.append(f"eps{k}")
            k += 1
        return out

    def matrix(self, names: Iterable[str]) -> np.ndarray:
        """Columns stacked as (n, len(names))."""
        return np.column_stack([self[c] for c in names])

    def slice(self, start: int, stop: int | None = None) -> "Record":
        return Record(self.t[start:stop], {k: v[start:stop] for k, v in self.columns.items()}, dict(self.meta))

    def with_columns(self, **cols: np.ndarray) -> "Record":
        new = dict(self.columns)
        new.update(cols)
        return Record(self.t, new, dict(self.meta))

    # ----------------------------------------------------------------- writing
    def write_csv(self, dest: str | Path | IO[str], extra_meta: Mapping[str, str] | None = None) -> None:
        """Write in the spec's format; metadata as ``# key: value`` lines."""
        meta = dict(self.meta)
        meta.update(extra_meta or {})
        names = ["t", *self.columns]
        for name in names:  # a name the reader would split or strip differently corrupts the file
            if not name or name != _one_line(name).strip() or "," in name or names.count(name) > 1:
                raise MeasurementError("cannot be written as a CSV column name (empty, padded, "
                                       "repeated, or with a comma or a line break)", column=name)
        data = np.column_stack([self.t, *self.columns.values()])
        own = not hasattr(dest, "write")
        f = open(dest, "w", encoding="utf-8", newline="") if own else dest
        try:
            for k, v in meta.items():
                f.write(f"# {_one_line(k)}: {_one_line(v)}\n")
            f.write(",".join(names) + "\n")
            # 16 digits for t: sub-µs resolution even for absolute (epoch, ~1.7e9 s) times
            np.savetxt(f, data, delimiter=",", fmt=["%.16g"] + ["%.10g"] * (len(names) - 1))
        finally:
            if own:
                f.close()

    def to_csv_text(self, extra_meta: Mapping[str, str] | None = None) -> str:
        buf = io.StringIO()
        self.write_csv(buf, extra_meta)
        return buf.getvalue()


def _one_line(v: object) -> str:
    """``v`` as text on one line (every line break ``str.splitlines`` knows becomes a space)."""
    return " ".join(str(v).splitlines())


# --------------------------------------------------------------------------- reading
def _split_header(lines: list[str], source: str | None) -> tuple[dict[str, str], int]:
    meta: dict[str, str] = {}
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s[1:].strip()
            k, sep, v = body.partition(":")
            if sep and k.strip() and " " not in k.strip():
                meta[k.strip()] = v.strip()
            continue
        return meta, i
    raise MeasurementError("no header row (the file is empty or only comments)", source=source)


def parse_csv(text: str, source: str | None = None) -> Record:
    """Parse measurement CSV text; checks numbers, finiteness and time (not the rig).

    Raises
    ------
    MeasurementError
        With the line and column of the first problem.
    """
    lines = text.removeprefix("\ufeff").splitlines()  # a byte-order mark, as spreadsheets write
    meta, hi = _split_header(lines, source)
    header = [h.strip() for h in lines[hi].split(",")]
    for j, h in enumerate(header):
        if not h:
            raise MeasurementError(f"empty column name at position {j + 1}", line=hi + 1, source=source)
    dup = {h for h in header if header.count(h) > 1}
    if dup:
        raise MeasurementError(f"duplicate column {sorted(dup)[0]!r}", line=hi + 1, source=source)
    if "t" not in header:
        raise MeasurementError("missing column 't' (time, s)", line=hi + 1, column="t", source=source)
    body = [(i + 1, ln) for i, ln in enumerate(lines[hi + 1:], start=hi + 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise MeasurementError("no data rows after the header", line=hi + 1, source=source)
    ncol = len(header)
    data = None
    try:
        # comments=None: no inline comments, exactly what _slow_parse accepts
        data = np.loadtxt(io.StringIO("\n".join(ln for _, ln in body)), delimiter=",", ndmin=2,
                          comments=None)
        if data.shape[1] != ncol:
            data = None
    except ValueError:
        data = None
    if data is None:
        data = _slow_parse(body, header, source)
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MeasurementError(f"value {float(data[r, c])!r} is not a finite number", line=body[r][0],
                               column=header[c], source=source)
    cols = {h: np.ascontiguousarray(data[:, j]) for j, h in enumerate(header)}
    t = cols.pop("t")
    _check_time(t, [ln for ln, _ in body], source)
    return Record(t, cols, meta)


def _slow_parse(body: list[tuple[int, str]], header: list[str], source: str | None) -> np.ndarray:
    out = np.empty((len(body), len(header)))
    for r, (lineno, ln) in enumerate(body):
        parts = ln.split(",")
        if len(parts) != len(header):
            raise MeasurementError(f"{len(parts)} fields, the header has {len(header)}", line=lineno, source=source)
        for c, p in enumerate(parts):
            try:
                out[r, c] = float(p)
            except ValueError:
                raise MeasurementError(f"{p.strip()!r} is not a number", line=lineno, column=header[c],
                                       source=source) from None
    return out


def _check_time(t: np.ndarray, linenos: list[int], source: str | None) -> None:
    if len(t) < 2:
        return
    dt = np.diff(t)
    nonpos = np.flatnonzero(dt <= 0)
    if nonpos.size:
        k = nonpos[0] + 1
        raise MeasurementError(f"time not increasing: t = {t[k]!r} after {t[k - 1]!r}", line=linenos[k],
                               column="t", source=source)
    period = float(np.median(dt))
    dev = np.abs(dt - period)
    k = int(np.argmax(dev))
    if dev[k] > UNIFORM_TOLERANCE * period:
        raise MeasurementError(
            f"non-uniform time: step {dt[k]:.6g} s between t = {t[k]:.6g} and {t[k + 1]:.6g}, "
            f"median step {period:.6g} s (allowed deviation {UNIFORM_TOLERANCE:.0%})",
            line=linenos[k + 1], column="t", source=source)


def read_csv(path: str | Path) -> Record:
    """Read a measurement file (see :func:`parse_csv`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MeasurementError("no such file", source=str(p)) from None
    except OSError as exc:
        raise MeasurementError(f"cannot be read: {exc.strerror or exc}", source=str(p)) from None
    except UnicodeDecodeError:
        raise MeasurementError("not a UTF-8 text file", source=str(p)) from None
    return parse_csv(text, source=str(p))


# --------------------------------------------------------------------------- rig checks
def required_columns(rig) -> tuple[str, ...]:
    """The columns a measurement of ``rig`` must have, ``t`` first."""
    return ("t", *rig.channels)


def check_against_rig(rec: Record, rig, *, source: str | None = None,
                      physical_limits: bool = True) -> None:
    """Raise MeasurementError if ``rec`` cannot be a measurement of ``rig``.

    Checks the kind, the required columns, the sample rate against
    ``sampling.rate`` (within 1 %) and, with ``physical_limits``, values far
    outside the physical range (torque beyond 1.5× the rig's limit, strain
    beyond 1 %).
    """
    kind = rec.kind
    missing = [c for c in required_columns(rig) if c not in rec]
    if missing:
        hint = ""
        if kind and kind != rig.kind:
            hint = f" (the file looks like a {kind} record, the rig {rig.name!r} is a {rig.kind})"
        raise MeasurementError(f"missing column{'s' if len(missing) > 1 else ''} "
                               f"{', '.join(map(repr, missing))} required for a {rig.kind} rig{hint}",
                               column=missing[0], source=source)
    if rec.n > 1:
        rate = rec.rate
        if abs(rate - rig.sampling.rate) > 0.01 * rig.sampling.rate:
            raise MeasurementError(f"sample rate {rate:.6g} Hz differs from the rig's sampling.rate = "
                                   f"{rig.sampling.rate:g} Hz", column="t", source=source)
    if not physical_limits:
        return
    limits: dict[str, float] = {}
    if rig.kind == "flexible_arm":
        limits["torque"] = 1.5 * rig.motor.peak_torque
        for c in rec.strain_columns():
            limits[c] = 1e-2
    else:
        limits.update(tau1=1.5 * rig.limits.tau1, tau2=1.5 * rig.limits.tau2, f3=1.5 * rig.limits.f3)
    for c, lim in limits.items():
        v = rec[c]
        k = int(np.argmax(np.abs(v)))
        if abs(v[k]) > lim:
            raise MeasurementError(f"value {v[k]:.6g} at t = {rec.t[k]:.6g} s is far outside the physical range "
                                   f"(|{c}| <= {lim:.6g})", column=c, source=source)


def record_from_arrays(t: np.ndarray, columns: Mapping[str, np.ndarray], meta: Mapping[str, str] | None = None) -> Record:
    """Build a Record, checking lengths and finiteness."""
    t = np.asarray(t, dtype=float)
    out = {}
    for k, v in columns.items():
        v = np.asarray(v, dtype=float)
        if v.shape != t.shape:
            raise MeasurementError(f"column {k!r} has {v.shape[0]} samples, t has {t.shape[0]}")
        out[k] = v
    return Record(t, out, dict(meta or {}))

