"""The mode-shape check: the thesis's measured mode shapes against model shapes.

Appendix B of seed 001 measured each mode's deflection at three points over
25 trials, normalised to point 3. This module compares them, point by point,
with the thesis's own theoretical shapes (``plant.thesis``) and, given a rig,
with that rig's assumed-mode shapes at the same ξ = x/L (normalised the same
way), for ``armlab modeshapes`` and the dashboard's plot.
"""

from __future__ import annotations

import numpy as np

from plant.flexarm.model import arm_model
from plant.rig import FlexArmRig
from plant.thesis import MeasuredTable, measured_table, measured_tables, theory_at_points


def _model_at(rig: FlexArmRig, t: MeasuredTable, boundary: str | None = None) -> np.ndarray:
    m = arm_model(rig, modes=max(t.mode, rig.model.modes), boundary=boundary)
    phi = m.modes.shape_xi(t.xi)[t.mode - 1]
    return phi / phi[-1]


def compare(name: str, rig: FlexArmRig | None = None) -> dict:
    """Per-point comparison of one measured table (e.g. "B01") with the theory and a rig's model."""
    t = measured_table(name)
    theory = theory_at_points(t)
    out = {
        "table": t.name, "arm": t.arm, "tip_mass": t.tip, "mode": t.mode, "xi": t.xi.tolist(),
        "trials": t.trials.tolist(),
        "measured_mean": t.mean.tolist(), "measured_std": t.std.tolist(),
        "theory": theory.tolist(),
        "theory_error": (t.mean - theory).tolist(),
        "theory_error_percent": [float(100 * (m - th) / th) if th != 0 else None for m, th in zip(t.mean, theory)],
    }
    if rig is not None:
        out["model"] = {}
        for b in ("clamped-free", "pinned-free"):
            sh = _model_at(rig, t, b)
            out["model"][b] = {"shape": sh.tolist(), "error": (t.mean - sh).tolist()}
        out["model_rig"] = rig.name
    return out


def all_tables() -> list[str]:
    return [t.name for t in measured_tables()]


def curve(name: str, rig: FlexArmRig | None = None, points: int = 101) -> dict:
    """Continuous shapes over ξ ∈ [0, 1] for plotting, normalised at measuring point 3."""
    from plant.thesis import XI_REF, fit_parameters, seed_shape

    t = measured_table(name)
    xi = np.linspace(0.0, 1.0, points)
    cands = [p for p in fit_parameters() if p.table == t.theory_table and p.mode == t.mode]
    p = next(c for c in cands if (c.pinned if t.mode == 1 else not c.delta_free))
    out = {"xi": xi.tolist(), "theory": seed_shape(p, xi, t.arm).tolist(), "xi_ref": XI_REF[t.arm]}
    if rig is not None:
        m = arm_model(rig, modes=max(t.mode, rig.model.modes))
        phi = m.modes.shape_xi(np.append(xi, t.xi[-1]))[t.mode - 1]
        out["model"] = (phi[:-1] / phi[-1]).tolist()
    return out
