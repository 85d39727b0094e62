"""Hub compliance: a torsional spring between rotor and clamp (θ measured on the motor side)."""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt
from analysis.spectra import mode_frequencies, peaks
from plant.effects import Effect


def _ringing(ctx, count: int) -> list[float]:
    """The most prominent peaks (Hz) of the θ̇ residual above the beam's modes and below 0.4/h
    (the tachometer's noise, fed back through a loop, rises towards Nyquist)."""
    fam = ctx.family
    e = ctx.data.Y[fam.burn:, 1] - ctx.nominal.pred[fam.burn:, 1]
    fmin = 1.2 * float(mode_frequencies(fam).max(initial=1.0))
    return peaks(e, ctx.data.h, fmin=fmin, count=count, fmax=0.4 / ctx.data.h)


def evidence(ctx) -> dict:
    found = _ringing(ctx, 1)
    return {"peak_hz": found[0] if found else float("nan")}


def explain(fit: dict, ev: dict, ctx) -> str:
    k = fit["params"]["stiffness"]
    c, sc = fit["vector"][0], fit["vector_sigma"][0] if fit["vector_sigma"] is not None else None
    sk = k * sc / c if sc is not None and c > 0 else None
    J = ctx.rig.motor.rotor_inertia_or_default(ctx.rig.hub.inertia)
    ring = f"at about {ev['peak_hz']:.0f} Hz" if np.isfinite(ev["peak_hz"]) else "above the beam's modes"
    return (f"The motor-side rate θ̇ rings {ring}, where the rigid-drive model has no mode, "
            f"and the beam's strain responds to the torque later than the motor angle does: the rotor and the beam "
            f"clamp are joined by a spring, not rigidly. Fitted torsional stiffness k = {fmt(k, sk, 'N m/rad')} "
            f"(rotor inertia {J:.3g} kg m², so the rotor rings near {np.sqrt(k / J) / (2 * np.pi):.0f} Hz against the arm). "
            + before_after(fit))


def _frequencies(ctx, k: float) -> np.ndarray:
    """Undamped mode frequencies (Hz) of the model with a compliant drive of stiffness k."""
    fam = ctx.family
    p = fam.plant(fam.truth([Effect("hub_compliance", {"stiffness": float(k)})]))
    lam = np.linalg.eigvals(p.params.Minv @ p.params.Kz)
    lam = np.sort(lam.real[lam.real > 1e-9])
    return np.sqrt(lam) / (2 * np.pi)


def _matching(ctx, f_peak: float) -> float | None:
    """The stiffness whose rotor mode (the mode a rigid drive lacks) sits at f_peak."""
    ks = np.geomspace(0.5, 1e5, 160)
    nominal = mode_frequencies(ctx.family)
    best, err = None, np.inf
    for k in ks:
        f = _frequencies(ctx, k)
        # the new mode: the one farthest from every nominal beam mode
        new = f[np.argmax([np.min(np.abs(fi - nominal)) if nominal.size else fi for fi in f])]
        e = abs(np.log(new / f_peak))
        if e < err:
            best, err = k, e
    if best is None or err > 0.1:
        return None
    lo, hi = best / 1.06, best * 1.06  # bisection on the monotone rotor-mode frequency
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        f = _frequencies(ctx, mid)
        new = f[np.argmax([np.min(np.abs(fi - nominal)) if nominal.size else fi for fi in f])]
        lo, hi = (mid, hi) if new < f_peak else (lo, mid)
    return float(np.sqrt(lo * hi))


def _grid(ctx):
    """Log-spaced stiffnesses, plus those that put the rotor mode on a peak of the θ̇ residual.

    An undamped rotor mode rings through tens of cycles per prediction window,
    so the error is small only within ~1 % of the right stiffness: only a start
    derived from the measured ringing frequency lands in that valley.
    """
    # stiffer than this puts the rotor mode beyond 80 % of Nyquist: not identifiable at this rate
    J = ctx.rig.motor.rotor_inertia_or_default(ctx.rig.hub.inertia)
    k_max = J * (2 * np.pi * 0.4 / ctx.data.h) ** 2
    ks = [k for k in np.geomspace(8.0, 8000.0, 10) if k <= k_max]
    for fp in _ringing(ctx, 3):
        k = _matching(ctx, fp)
        if k is not None:
            ks.append(k)
    return [np.array([1.0 / k]) for k in sorted(ks, reverse=True)]


SIGNATURE = Signature(
    id="hub_compliance", kinds=("flexible_arm",), vector=("flexibility",),
    to_params=lambda v, ctx: {"stiffness": float(1.0 / max(v[0], 1e-5))},
    probe=lambda ctx: np.array([1.0 / 300.0]),
    bounds=lambda ctx: (np.array([1e-5]), np.array([2.0])),
    grid=lambda ctx: _grid(ctx),
    smooth=False, evidence=evidence, explain=explain,
)
