"""The thesis's tables (seed 001) and the shape formulas that reproduce them.

The CSV files in ``data/thesis/`` are the thesis's own numbers (see its
README). Two uses:

* regression targets for the shape formulas: the theoretical tables follow
  seed appendix E literally — mode 1 is the pinned-with-hub-inertia shape
  (seed eq. 32, corrected: physics-notes §6 F16) shifted to the rotating
  frame, modes 2–3 the clamped-free shape (seed eq. 34, F15) — with the
  per-mode (β, I*) fitted in ``theory_fit_parameters.csv`` (physics-notes §9:
  the frequency equations alone cannot reproduce them);
* the measured mode shapes (appendix B, 25 trials at three points) to compare
  with any model's shapes.

Tables are normalised to 1 at measuring point 3 (ξ = 0.65 thick, 0.9898 thin).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

XI_REF = {"thick": 0.65, "thin": 0.9898, "double_thin": 0.9898}
THEORY_TABLES = {
    "T1": ("thick", False), "T2": ("thin", False), "T3": ("double_thin", False),
    "T4": ("thick", True), "T5": ("thin", True), "T6": ("double_thin", True),
}


def data_dir() -> Path:
    """``data/thesis`` of the source tree, or ``$ARMLAB_THESIS_DIR``."""
    env = os.environ.get("ARMLAB_THESIS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "data" / "thesis"


def _rows(name: str) -> list[dict[str, str]]:
    with open(data_dir() / name, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- shape formulas
def shape_pinned_hub(xi, beta: float, i_star: float) -> np.ndarray:
    """Seed eq. (32), corrected (F16), in the rotating frame; unnormalised.

    r = sin βξ − sinh βξ + δ[cosh βξ − cos βξ − (2I*/β³) sinh βξ],
    δ = (sin β + sinh β)/(cos β + cosh β − (2I*/β³) sinh β), φ = r + (2δI*/β²) ξ
    (physics-notes (2.6), I* = 1/η; free tip without tip inertia).
    """
    xi = np.asarray(xi, dtype=float)
    k = 2.0 * i_star / beta**3
    delta = (np.sin(beta) + np.sinh(beta)) / (np.cos(beta) + np.cosh(beta) - k * np.sinh(beta))
    bx = beta * xi
    r = np.sin(bx) - np.sinh(bx) + delta * (np.cosh(bx) - np.cos(bx) - k * np.sinh(bx))
    return r + 2.0 * delta * i_star / beta**2 * xi


def clamped_delta(beta: float) -> float:
    """δ(β) = (sinh β + sin β)/(cosh β + cos β) of seed eq. (34) (the r''(1) = 0 condition)."""
    return float((np.sinh(beta) + np.sin(beta)) / (np.cosh(beta) + np.cos(beta)))


def shape_clamped(xi, beta: float, delta: float | None = None) -> np.ndarray:
    """Seed eq. (34), sign corrected (F15): sin βξ − sinh βξ + δ(cosh βξ − cos βξ); unnormalised."""
    xi = np.asarray(xi, dtype=float)
    d = clamped_delta(beta) if delta is None else delta
    bx = beta * xi
    return np.sin(bx) - np.sinh(bx) + d * (np.cosh(bx) - np.cos(bx))


def normalise(values: np.ndarray, xi: np.ndarray, xi_ref: float, shape) -> np.ndarray:
    return values / shape(np.array([xi_ref]))[0]


# --------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class FitParameters:
    table: str
    mode: int
    shape_model: str
    beta: float
    i_star: float
    delta: float | None

    @property
    def pinned(self) -> bool:
        return self.shape_model.startswith("pinned")

    @property
    def delta_free(self) -> bool:
        return "both free" in self.shape_model


@lru_cache(maxsize=1)
def fit_parameters() -> tuple[FitParameters, ...]:
    out = []
    for r in _rows("theory_fit_parameters.csv"):
        out.append(FitParameters(r["table"], int(r["mode"]), r["shape_model"], float(r["beta"]),
                                 float(r["I_star"]), float(r["delta"]) if r["delta"] else None))
    return tuple(out)


def theory_table(table: str) -> tuple[np.ndarray, np.ndarray]:
    """(ξ (p,), shapes (3, p)) of theory table T1..T6."""
    stem = {"T1": "thick_notip", "T2": "thin_notip", "T3": "double_thin_notip",
            "T4": "thick_tip", "T5": "thin_tip", "T6": "double_thin_tip"}[table]
    rows = _rows(f"theory_{table}_{stem}.csv")
    xi = np.array([float(r["xi"]) for r in rows])
    return xi, np.array([[float(r[f"mode{k}"]) for r in rows] for k in (1, 2, 3)])


def seed_shape(p: FitParameters, xi: np.ndarray, arm: str) -> np.ndarray:
    """The seed's shape for fitted parameters p at ξ, normalised to 1 at measuring point 3."""
    if p.pinned:
        f = lambda z: shape_pinned_hub(z, p.beta, p.i_star)  # noqa: E731
    else:
        d = p.delta if p.delta_free else None
        f = lambda z: shape_clamped(z, p.beta, d)  # noqa: E731
    return f(xi) / f(np.array([XI_REF[arm]]))[0]


def reproduce_theory(table: str, delta_free_mode3: bool = False) -> dict[int, np.ndarray]:
    """Residual (table − formula) per mode at the table's points (normalisation row excluded).

    Mode 1 uses seed eq. (32), modes 2–3 eq. (34) with δ(β); with
    ``delta_free_mode3`` mode 3 uses the fit with δ free (physics-notes §9: the
    thesis's mode-3 values carry a 1e-5 cancellation error of its own).
    """
    arm, _ = THEORY_TABLES[table]
    xi, vals = theory_table(table)
    keep = np.abs(xi - XI_REF[arm]) > 1e-9
    out = {}
    for mode in (1, 2, 3):
        cands = [p for p in fit_parameters() if p.table == table and p.mode == mode]
        if mode == 1:
            p = next(c for c in cands if c.pinned)
        elif mode == 3 and delta_free_mode3:
            p = next(c for c in cands if c.delta_free)
        else:
            p = next(c for c in cands if not c.pinned and not c.delta_free)
        out[mode] = (vals[mode - 1] - seed_shape(p, xi, arm))[keep]
    return out


# --------------------------------------------------------------------------- measured
@dataclass(frozen=True)
class MeasuredTable:
    """One measured mode-shape table: 25 trials × 3 points, normalised to point 3."""

    name: str           # e.g. "B01"
    arm: str            # thick | thin | double_thin
    tip: bool
    mode: int
    xi: np.ndarray      # (3,) measuring points x/L
    trials: np.ndarray  # (25, 3)
    theory_table: str   # T1..T6

    @property
    def mean(self) -> np.ndarray:
        return self.trials.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        return self.trials.std(axis=0, ddof=1)


@lru_cache(maxsize=None)
def measured_tables() -> tuple[MeasuredTable, ...]:
    pos = {r["measured_table"]: r for r in _rows("gauge_positions.csv")}
    out = []
    for f in sorted(data_dir().glob("measured_B*_mode*.csv")):
        parts = f.stem.split("_")  # measured, B01, <arm...>, tip|notip, modeK
        name, mode = parts[1], int(parts[-1][4:])
        tip = parts[-2] == "tip"
        arm = "_".join(parts[2:-2])
        info = pos[f"B.{int(name[1:])}"]
        xi = np.array([float(info["xi_point1"]), float(info["xi_point2"]), float(info["xi_point3_norm"])])
        trials = np.array([[float(r["point1"]), float(r["point2"]), float(r["point3"])] for r in _rows(f.name)])
        out.append(MeasuredTable(name, arm, tip, mode, xi, trials, info["theory_table"]))
    return tuple(out)


def measured_table(name: str) -> MeasuredTable:
    """A measured table by name ("B01" … "B14") or file stem."""
    for t in measured_tables():
        if name in (t.name, f"measured_{t.name}") or name.startswith(f"measured_{t.name}_"):
            return t
    raise KeyError(f"no measured table {name!r}; known: {', '.join(t.name for t in measured_tables())}")


def theory_at_points(t: MeasuredTable) -> np.ndarray:
    """The thesis's theoretical shape (table's fitted formula) at the measuring points, (3,)."""
    cands = [p for p in fit_parameters() if p.table == t.theory_table and p.mode == t.mode]
    p = next(c for c in cands if (c.pinned if t.mode == 1 else not c.delta_free))
    return seed_shape(p, t.xi, t.arm)


def refine_fit(table: str, mode: int, delta_free: bool = False) -> tuple[FitParameters, np.ndarray]:
    """Refit the CSV's (β, I*) [and δ] to full precision; returns (parameters, residual).

    ``theory_fit_parameters.csv`` prints β to 5 decimals; the shapes are
    sensitive enough that this rounding alone leaves ~1e-5 residuals. Starting
    from the printed values, a least-squares refit recovers parameters that
    round to the printed ones and reproduce the table to its 6-decimal rounding.
    """
    from scipy.optimize import least_squares

    arm, _ = THEORY_TABLES[table]
    xi, vals = theory_table(table)
    keep = np.abs(xi - XI_REF[arm]) > 1e-9
    cands = [p for p in fit_parameters() if p.table == table and p.mode == mode]
    if mode == 1:
        p0 = next(c for c in cands if c.pinned)
    else:
        p0 = next(c for c in cands if not c.pinned and c.delta_free == delta_free)
    y = vals[mode - 1][keep]

    def make(v: np.ndarray) -> FitParameters:
        if p0.pinned:
            return FitParameters(table, mode, p0.shape_model, v[0], v[1], None)
        return FitParameters(table, mode, p0.shape_model, v[0], 0.0, v[1] if delta_free else None)

    x0 = [p0.beta, p0.i_star] if p0.pinned else ([p0.beta, p0.delta] if delta_free else [p0.beta])
    sol = least_squares(lambda v: seed_shape(make(v), xi, arm)[keep] - y, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    p = make(sol.x)
    return p, y - seed_shape(p, xi, arm)[keep]
