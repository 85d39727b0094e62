"""Characterise the rig from experiments (issue 9): ``identify(rig, record)``.

The step before the analysis engine: a lab identifies its rig before it
looks for missing physics (seed 001 appendices B and G, seed 002 §2). From
what the record holds, one of three experiments is recognised
(:func:`choose_method`) and analysed:

* ``free`` — a free vibration (a tap, or a release after a move; hub free or
  locked): natural frequencies and damping from the strain spectra
  (``spectral``, ``decay``), mode shapes against the model's (``shapes``);
* ``sweep`` — a torque sweep or PRBS: the frequency response torque → θ̇ and
  → each strain with coherence, and a fitted transfer function (``frf``,
  ``tffit``);
* ``ramp`` — a slow torque ramp in both directions: J_T, Coulomb and viscous
  friction with confidence intervals (``ramp``).

Each result is compared with the rig file's model and turned into proposed
rig-file corrections (``corrections``). The result is one JSON-safe dict
(docs/identify.md describes every field, for the dashboard's plots).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from analysis.identify.common import (HUB_STATES, METHODS, IdentifyError, check_choice, check_uniform, jsonable)
from plant.measurement import Record
from plant.rig import FlexArmRig, Rig, rig_digest

__all__ = ["identify", "choose_method", "IdentifyError", "METHODS", "HUB_STATES"]

STRUCTURES = ("auto", "motor", "arm")


def choose_method(rec: Record) -> tuple[str, str]:
    """Which experiment a record is, and why (the rules of docs/identify.md §Method choice).

    1. the torque ends in a constant stretch of ≥ 30 % of the record (≥ 1 s): a release → ``free``;
    2. the hub angle stays within 0.02 rad while the strains ring: a tap on a held hub → ``free``;
    3. the torque is slow (< 2 % of its variance above 1 Hz) and takes both signs → ``ramp``;
    4. the torque is active ≥ 50 % of the time with ≥ 10 % of its variance above 1 Hz → ``sweep``.
    """
    if "torque" not in rec:
        return "free", "no torque column: a free vibration"
    tq = np.asarray(rec["torque"], float)
    peak = float(np.max(np.abs(tq)))
    if peak == 0.0:
        return "free", "the torque is zero throughout: a free vibration (a tap)"
    h = rec.period
    n = rec.n
    moved = np.flatnonzero(np.abs(np.diff(tq)) > 1e-6 * peak)
    tail = n - (moved[-1] + 1) if moved.size else n
    if tail * h >= 1.0 and tail >= 0.3 * n:
        return "free", f"the torque is constant for the last {tail * h:.3g} s: a release, then free vibration"
    strains = rec.strain_columns()
    if "theta" in rec and strains and np.ptp(rec["theta"]) < 0.02 and np.max(np.std(rec.matrix(strains), axis=0)) > 0:
        return "free", "the hub angle stays within 0.02 rad: a free vibration with the hub held"
    x = tq - tq.mean()
    P = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(n, h)
    hf = float(P[f > 1.0].sum() / max(P.sum(), 1e-300))
    both = tq.max() > 0.1 * peak and tq.min() < -0.1 * peak
    if hf < 0.02 and both:
        return "ramp", f"the torque is slow ({100 * hf:.2g} % of its variance above 1 Hz) and takes both signs: a ramp"
    active = float(np.mean(np.abs(tq) > 1e-3 * peak))
    if active >= 0.5 and hf >= 0.1:
        return "sweep", (f"the torque is active {100 * active:.0f} % of the time with {100 * hf:.0f} % of its "
                         "variance above 1 Hz: a sweep or PRBS")
    raise IdentifyError("torque", f"{100 * hf:.2g} % of the variance above 1 Hz, active {100 * active:.0f} % "
                        f"of the time, constant for the last {tail * h:.3g} s",
                        "cannot tell which experiment this is (free vibration, sweep or ramp); pass method")


def identify(rig: Rig, rec: Record, method: str = "auto", hub: str = "auto", structure: str = "auto",
             max_modes: int = 6) -> dict[str, Any]:
    """Identify the rig from one experiment and propose rig-file corrections.

    Parameters
    ----------
    rig : the rig file the experiment ran with (a flexible arm)
    rec : the measurement (spec §1 columns; each method needs only its own)
    method : ``auto`` | ``free`` | ``sweep`` | ``ramp``
    hub : free vibration only: ``auto`` (from the hub rate) | ``free`` | ``locked``
    structure : sweep only: ``auto`` | ``motor`` (seed 002) | ``arm``
    max_modes : free vibration: at most this many modes

    Returns
    -------
    dict, JSON-safe: ``rig``, ``rig_digest``, ``method``, ``method_reason``,
    the method's section (``free`` | ``sweep`` | ``ramp``), ``comparison``
    (measured beside the model), ``corrections`` (``proposals``, ``effects``)
    and ``warnings``. See docs/identify.md.

    Raises
    ------
    plant.errors.InputError
        A rig that is not a flexible arm, an unknown option, or a record that
        cannot support the method (the message names the column or value).
    """
    from analysis.identify import corrections, methods

    if not isinstance(rig, FlexArmRig):
        raise IdentifyError("rig.kind", getattr(rig, "kind", None), "identification needs a flexible_arm rig")
    check_choice("method", method, METHODS)
    check_choice("hub", hub, HUB_STATES)
    check_choice("structure", structure, STRUCTURES)
    if isinstance(max_modes, bool) or not isinstance(max_modes, int) or not 1 <= max_modes <= 12:
        raise IdentifyError("max_modes", max_modes, "must be an integer between 1 and 12")
    check_uniform(rec, 512, "identification")
    if abs(rec.rate - rig.sampling.rate) > 0.01 * rig.sampling.rate:
        raise IdentifyError("t", f"{rec.rate:.6g} Hz", f"the sample rate differs from the rig's sampling.rate = "
                            f"{rig.sampling.rate:g} Hz")
    chosen, reason = choose_method(rec) if method == "auto" else (method, "as requested")
    if chosen == "free":
        section, obs, effects, warnings = methods.run_free(rig, rec, hub, max_modes)
    elif chosen == "sweep":
        section, obs, effects, warnings = methods.run_sweep(rig, rec, structure)
    else:
        section, obs, effects, warnings = methods.run_ramp(rig, rec)
    pred = corrections.predict(rig, obs)
    nominal = corrections.nominal_values(rig, obs)
    # "model" is the rig file's exact value (the continuum's frequency equation), the reference of the
    # corrections; "nominal" the assumed-modes model's, with its own error against the exact
    comparison = [{"quantity": o.label, "kind": o.kind, "mode": o.mode or None, "unit": o.unit, "measured": o.value,
                   "sd": o.sd, "sigma": o.sigma, "model": p,
                   "error_percent": 100.0 * (o.value / p - 1.0) if np.isfinite(p) else None,
                   "z": (o.value - p) / o.sigma if np.isfinite(p) else None,
                   "nominal": q if np.isfinite(q) else None,
                   "nominal_error_percent": 100.0 * (q / p - 1.0) if np.isfinite(p) and np.isfinite(q) else None,
                   "source": o.source} for o, p, q in zip(obs, pred, nominal)]
    fixes = corrections.propose(rig, obs)
    fixes["effects"] = effects
    out = {"rig": rig.name, "rig_digest": rig_digest(rig), "method": chosen, "method_reason": reason,
           chosen: section, "comparison": comparison, "corrections": fixes, "warnings": warnings,
           "record": {"samples": rec.n, "rate_hz": rec.rate, "duration_s": rec.duration,
                      "columns": ["t", *rec.columns]}}
    return jsonable(out)
