"""The thesis's theoretical mode-shape tables, reproduced by the seed's shape formulas.

physics-notes §9: the tables follow appendix E literally — mode 1 is the
pinned-with-hub-inertia shape (seed eq. 32, corrected F16) in the rotating
frame, modes 2–3 the clamped-free shape (seed eq. 34, F15) — with per-mode
(β, I*) that are *not* roots of the frequency equations.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant.thesis import (
    THEORY_TABLES, fit_parameters, measured_tables, refine_fit, reproduce_theory, theory_at_points,
)

TABLES = list(THEORY_TABLES)


def _printed(table, mode, delta_free=False):
    c = [p for p in fit_parameters() if p.table == table and p.mode == mode]
    return next(p for p in c if (p.pinned if mode == 1 else (not p.pinned and p.delta_free == delta_free)))


@pytest.mark.parametrize("table", TABLES)
@pytest.mark.parametrize("mode", [1, 2])
def test_modes_1_and_2_reproduced_to_5e_6(table, mode):
    p, r = refine_fit(table, mode)
    printed = _printed(table, mode)
    # the refit is the CSV's fit, to the digits it prints (β: 5 decimals, I*: 4 significant)
    assert abs(p.beta - printed.beta) <= 5e-6
    if mode == 1:
        assert abs(p.i_star - printed.i_star) <= 5e-5
    assert np.sqrt(np.mean(r**2)) <= 5e-6
    assert np.abs(r).max() <= 1e-5


@pytest.mark.parametrize("table", TABLES)
def test_mode_3(table):
    """Mode 3 with δ(β) is off by ~1e-5: the thesis's own cancellation of sinh against cosh at
    β ≈ 7.8 (physics-notes §9). Freeing δ (a 7th-digit change) reproduces it to rounding."""
    _, r = refine_fit(table, 3)
    assert np.sqrt(np.mean(r**2)) <= 2e-5 and np.abs(r).max() <= 5e-5
    p, r = refine_fit(table, 3, delta_free=True)
    assert np.sqrt(np.mean(r**2)) <= 5e-6
    assert abs(p.delta - _printed(table, 3, True).delta) <= 1e-6


def test_printed_parameters_alone_leave_rounding_of_beta():
    """With β rounded to 5 decimals the residual is ~1e-5 — why the refit is needed."""
    worst = max(np.abs(reproduce_theory(t)[2]).max() for t in TABLES)
    assert 5e-6 < worst < 5e-5


def test_measured_tables_against_theory(capsys):
    """All 14 measured tables (25 trials, 3 points) loaded and compared per point."""
    tables = measured_tables()
    assert len(tables) == 14 and all(t.trials.shape == (25, 3) for t in tables)
    with capsys.disabled():
        print("\nmeasured mean vs thesis theory at the measuring points (point 2; point 3 ≡ 1):")
        for t in tables:
            th = theory_at_points(t)
            err = t.mean - th
            print(f"  {t.name} {t.arm:11s} {'tip' if t.tip else 'no tip':6s} mode {t.mode}: "
                  f"point1 {err[0]:+.2e}  point2 {err[1]:+.4f} ({100 * err[1] / th[1]:+.1f} %, "
                  f"sd {t.std[1]:.4f})")
    for t in tables:
        th = theory_at_points(t)
        assert np.all(t.trials[:, 2] == 1.0)
        rel = abs(t.mean[1] - th[1]) / abs(th[1])
        # physics-notes / data README: mode 1 agrees to < 1 %, modes 2–3 by 2–14 %
        assert rel < (0.01 if t.mode == 1 else 0.15), t.name
