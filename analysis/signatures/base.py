"""What the analysis knows about an effect: its signature, how it is fitted, how it is explained.

The plant side of an effect (its physics term and bounds) lives in
``plant/effects/<id>.py``; the analysis side, here, in
``analysis/signatures/<id>.py``, one :class:`Signature` each:

* ``vector``: the parameters the optimiser moves, in a space where the
  prediction error is close to linear (a flexibility 1/k rather than a
  stiffness k, (α cos ψ, α sin ψ) rather than a tilt angle and azimuth),
  with ``to_params`` back to the effect's own parameters;
* ``probe``: a typical, clearly visible magnitude, used for the first
  Gauss–Newton step from "effect absent";
* ``grid``: starting points for effects whose error is not smooth in the
  parameter (a dead band, a clip level, an integer mode count);
* ``evidence``: statistics of the nominal model's residual that point to the
  effect (computed once from the nominal run), and ``explain``: the
  plain-language paragraph returned in the JSON.

The torque residual. Over one prediction window a constant unmodelled hub
torque d makes the hub angle error grow as d t²/(2J_T) (and the rate error
as d t/J_T); fitting that curve to each window's θ error gives one
torque-residual sample per window (``window_torque``). Friction, a tilted
base or a clipped torque show up there as patterns in θ̇, θ or u.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np


@dataclass(frozen=True)
class Context:
    """What a signature may look at: the rig, the data and the nominal run."""

    rig: Any
    data: Any           # analysis.data.Data
    family: Any         # ArmFamily / ScaraFamily
    nominal: Any        # Evaluation of the current model (no candidate effect)
    windows: Mapping[str, np.ndarray] = field(default_factory=dict)  # window statistics


@dataclass(frozen=True)
class Signature:
    id: str
    kinds: tuple[str, ...]
    vector: tuple[str, ...]
    to_params: Callable[[np.ndarray, Context], dict]
    probe: Callable[[Context], np.ndarray]
    bounds: Callable[[Context], tuple[np.ndarray, np.ndarray]]
    evidence: Callable[[Context], dict]
    explain: Callable[[dict, dict, Context], str]
    grid: Callable[[Context], Sequence[np.ndarray]] | None = None
    smooth: bool = True  # False: grid, then bounded scalar search (no Gauss–Newton)
    doc: str = ""
    # the arguments of analysis.usersig.generic_signature that built it (None: a library signature);
    # its functions are closures, so another process rebuilds it from these (analysis.transfer)
    recipe: tuple | None = field(default=None, compare=False, repr=False)


def fmt(value: float, sigma: float | None, unit: str) -> str:
    """"0.052 ± 0.003 N m" with sensible digits."""
    if sigma is None or not np.isfinite(sigma) or sigma <= 0:
        return f"{value:.3g} {unit}".strip()
    digits = max(0, -int(np.floor(np.log10(sigma))) + 1)
    if abs(value) >= 1e4 or (value != 0 and abs(value) < 1e-3):
        return f"{value:.3g} ± {sigma:.2g} {unit}".strip()
    return f"{value:.{digits}f} ± {sigma:.{digits}f} {unit}".strip()


def before_after(fit: dict) -> str:
    b, a = fit["fit_before"], fit["fit_after"]
    return (f"Adding it changes the prediction fit from {b:.1f} % to {a:.1f} % "
            f"(normalised error {fit['cost_before']:.3g} → {fit['cost_after']:.3g}, "
            f"{100 * fit['error_reduction']:.0f} % of the error removed).")


# --------------------------------------------------------------------------- window statistics
def window_torque(ctx_family, ev) -> dict[str, np.ndarray]:
    """Per prediction window: the equivalent unmodelled hub torque and the state in it.

    Returns arrays (one entry per window): ``d`` (N m), ``omega`` (mean
    measured θ̇, rad/s), ``theta`` (mean θ, rad), ``u`` (mean command, N m),
    ``umax`` (max |u|), ``t0`` (window start, s).
    """
    fam = ctx_family
    data = fam.data
    k, burn = fam.horizon, fam.burn
    n = data.n
    J = fam.plant(fam.truth([])).model.J_T
    tj = np.arange(k) * data.h
    basis = 0.5 * tj**2 / J
    bb = float(basis @ basis)
    d, om, th, uu, um, t0 = [], [], [], [], [], []
    for s0 in range(burn, n - k + 1, k):
        e = data.Y[s0:s0 + k, 0] - ev.pred[s0:s0 + k, 0]
        d.append(float(basis @ e) / bb)
        om.append(float(np.mean(data.Y[s0:s0 + k, 1])))
        th.append(float(np.mean(data.Y[s0:s0 + k, 0])))
        seg = data.U[s0:s0 + k, 0]
        uu.append(float(np.mean(seg)))
        um.append(float(np.max(np.abs(seg))))
        t0.append(float(data.t[s0]))
    return {k_: np.array(v) for k_, v in
            dict(d=d, omega=om, theta=th, u=uu, umax=um, t0=t0).items()}


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / den) if den > 0 else 0.0
