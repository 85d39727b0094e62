"""Shared pieces of the identification: errors, column checks, JSON-safe values, plot decimation."""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

from plant.errors import InputError, MeasurementError
from plant.measurement import Record

METHODS = ("auto", "free", "sweep", "ramp")
HUB_STATES = ("auto", "free", "locked")
PLOT_POINTS = 1500  # a spectrum or FRF sent to the dashboard has at most this many points


class IdentifyError(InputError):
    """The record cannot support the requested identification (names field, value and rule)."""

    def __init__(self, field: str, value: object, rule: str):
        self.key, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {value!r}: {rule}" if value is not None else f"{field}: {rule}")


def check_choice(field: str, value: str, allowed: Iterable[str]) -> str:
    allowed = tuple(allowed)
    if value not in allowed:
        raise IdentifyError(field, value, f"must be one of {', '.join(allowed)}")
    return value


def require_columns(rec: Record, names: Iterable[str], what: str) -> None:
    """MeasurementError naming the first missing column needed for ``what``."""
    missing = [c for c in names if c not in rec]
    if missing:
        raise MeasurementError(f"missing column{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}, "
                               f"needed for {what}", column=missing[0])


def check_uniform(rec: Record, min_samples: int, what: str) -> float:
    """Sample time h (s) of a record long enough for ``what``; raises IdentifyError otherwise."""
    if rec.n < min_samples:
        raise IdentifyError("record", f"{rec.n} samples", f"{what} needs at least {min_samples} samples")
    h = rec.period
    if not np.isfinite(h) or h <= 0:
        raise IdentifyError("t", h, "must be strictly increasing with a finite sample time")
    return h


def jsonable(o: Any) -> Any:
    """Plain JSON: numpy → Python, non-finite floats → None, complex → {"re", "im"}."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (complex, np.complexfloating)):
        return {"re": jsonable(float(o.real)), "im": jsonable(float(o.imag))}
    if isinstance(o, (float, np.floating)):
        v = float(o)
        return v if math.isfinite(v) else None
    if o is None or isinstance(o, str):
        return o
    return str(o)


def plot_indices(f: np.ndarray, keep: Iterable[int] = (), points: int = PLOT_POINTS) -> np.ndarray:
    """Indices of a frequency grid thinned for plotting on a log axis, always keeping ``keep``.

    Log-spaced picks above the first bin (a Bode or spectrum plot is read on
    a log axis), plus the given indices (the peaks), sorted and unique.
    """
    n = len(f)
    if n <= points:
        return np.arange(n)
    pos = np.flatnonzero(f > 0)
    lo, hi = f[pos[0]], f[-1]
    grid = np.geomspace(lo, hi, points)
    idx = np.clip(np.searchsorted(f, grid), 0, n - 1)
    return np.unique(np.concatenate([idx, np.fromiter(keep, int, -1)]))


def db(x: np.ndarray) -> np.ndarray:
    """20 log10 |x| (−inf-safe: zeros become −400 dB)."""
    return 20.0 * np.log10(np.maximum(np.abs(x), 1e-20))
