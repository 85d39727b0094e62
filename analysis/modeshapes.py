"""The mode-shape check: the thesis's measured mode shapes against model shapes.

Appendix B of seed 001 measured each mode's deflection at three points over
25 trials, normalised to point 3. This module compares them, point by point,
with the thesis's own theoretical shapes (``plant.thesis``) and, given a rig,
with that rig's assumed-mode shapes at the same ξ = x/L (normalised the same
way), for ``armlab modeshapes`` and the dashboard's plot.
"""

from __future__ import annotations

from functools import lru_cache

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
    out["own_arm"] = own_arm(name)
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


# --------------------------------------------------------------------------- the thesis's own arms
# Each thesis table is of one of the thesis's arms (thick, thin, double thin; with or without its tip mass),
# whose hubs are heavy beside their beams. Comparing it with the user's rig (a light hub: η ≈ 0.01) compares
# two different arms. So each arm gets its own nondimensional model, fitted to its own tables: the hub ratio
# η = I_h/(ρAL³) from the tables without the tip mass, the tip ratio μ = M/(ρAL) from those with it (tip
# inertia neglected), pinned-free modes (physics-notes §2).

SE_FLOOR = 1e-4   # the tables' last printed digit: the standard error is never taken below it
NOTE = ("Three points normalised to the third: point 3 is 1 by construction and point 1, at the clamp, is near "
        "0, so each table carries one informative number (point 2). A MAC over three such points cannot tell "
        "mode shapes apart; the point-2 gap in standard errors (z) is the test.")


@lru_cache(maxsize=4096)
def _modes(eta: float, mu: float):
    """The pinned-free modes 1–3 of a unit beam with hub ratio η and tip ratio μ (one root search serves
    every table of the arm at these ratios)."""
    from plant.flexarm.modes import arm_modes
    return arm_modes("pinned-free", 3, 1.0, mu, 0.0, eta)


def _own_shape(t: MeasuredTable, eta: float, mu: float) -> np.ndarray:
    phi = _modes(float(eta), float(mu)).shape_xi(t.xi)[t.mode - 1]
    return phi / phi[-1]


def _se(t: MeasuredTable) -> float:
    """Standard error of the table's point-2 mean (sd/√n, at least the printed digit)."""
    return max(float(t.std[1]) / np.sqrt(len(t.trials)), SE_FLOOR)


def _fit_ratio(tables: list[MeasuredTable], shape) -> tuple[float, float]:
    """(value, sd) of one ratio r > 0 fitted in ln r ∈ [−9, 6] to the tables' point 2 by weighted least
    squares (one parameter: a bounded Brent search, then the sd from the residuals' slope)."""
    from scipy.optimize import minimize_scalar

    def res(lr: float) -> np.ndarray:
        return np.array([(shape(t, float(np.exp(lr)))[1] - t.mean[1]) / _se(t) for t in tables])
    best = minimize_scalar(lambda lr: float(res(lr) @ res(lr)), bounds=(-9.0, 6.0), method="bounded",
                           options={"xatol": 1e-3})
    lr = float(best.x)
    J = (res(lr + 1e-4) - res(lr - 1e-4)) / 2e-4
    dof = max(1, len(tables) - 1)
    scale = max(1.0, float(best.fun) / dof)    # the fit's scatter where it exceeds the tables' own errors
    sd_ln = float(np.sqrt(scale / max(float(J @ J), 1e-300)))
    r = float(np.exp(lr))
    return r, r * sd_ln


def fit_arm(tables: list[MeasuredTable]) -> dict:
    """η (from the tables without a tip mass) and μ (from those with it, η held) of one arm, ±1 sd."""
    bare = [t for t in tables if not t.tip]
    eta, eta_sd = _fit_ratio(bare, lambda t, x: _own_shape(t, x, 0.0))
    tipped = [t for t in tables if t.tip]
    mu, mu_sd = _fit_ratio(tipped, lambda t, x: _own_shape(t, eta, x)) if tipped else (0.0, 0.0)
    return {"eta": eta, "eta_sd": eta_sd, "mu": mu, "mu_sd": mu_sd, "tables": [t.name for t in tables]}


@lru_cache(maxsize=None)
def thesis_arm(arm: str) -> dict:
    """The thesis arm ``arm`` ("thick", "thin", "double_thin") as nondimensional ratios fitted to its tables:
    {"arm", "eta", "eta_sd", "mu", "mu_sd", "tables"} (η = I_h/(ρAL³), μ = M/(ρAL) of its tip mass, ±1 sd)."""
    tabs = [t for t in measured_tables() if t.arm == arm]
    if not tabs:
        raise ValueError(f"arm {arm!r}: the thesis has thick, thin and double_thin")
    return {"arm": arm, **fit_arm(tabs)}


def own_arm(name: str, arms: dict | None = None) -> dict:
    """One table against its own arm's fitted model: the shape at the points, the error, point 2's z."""
    t = measured_table(name)
    a = (arms or {}).get(t.arm) or thesis_arm(t.arm)
    sh = _own_shape(t, a["eta"], a["mu"] if t.tip else 0.0)
    z = float((t.mean[1] - sh[1]) / _se(t))
    # a hub this heavy pins the beam's root as a clamp would: its tables bound η from below, no more
    hub = ("the hub acts as a clamp: the tables cannot tell it from one" if a["eta_sd"] > a["eta"]
           else "a heavy hub" if a["eta"] > 1 else "a light hub")
    return {"hub": hub, "eta": a["eta"], "eta_sd": a["eta_sd"], "mu": a["mu"] if t.tip else 0.0,
            "mu_sd": a["mu_sd"] if t.tip else 0.0, "shape": sh.tolist(), "error": (t.mean - sh).tolist(),
            "z_point2": z, "flagged": bool(abs(z) > 3.0), "note": NOTE}
