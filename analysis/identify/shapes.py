"""Mode shapes from the gauges' relative amplitudes, against the model's (seed 001 appendix B).

A gauge reads surface strain ε_k = (t/2) u''(x_k) (spec §1, physics-notes §4),
so the amplitudes C_k of one mode at the gauges are its *curvature* shape
sampled at x_k. The measured shape is C_k / C_ref (complex; a classically
damped mode is real: phase 0° or 180°), the reference being the gauge with
the largest model curvature (never a near-node). The model's shape of the
same mode is (t/2) Σⱼ φⱼ''(x_k) vⱼ with v the mode's eigenvector:

* hub free (released): the flexible eigenvectors of M_L z̈ + K_L z = 0, (1.9),
  z = [θ, q] — the hub turns in these modes;
* hub locked (clamped): the eigenvectors of M_qq q̈ + K q = 0.

The agreement is the modal assurance criterion
MAC = |φ_mᴴ φ_a|² / ((φ_mᴴ φ_m)(φ_aᴴ φ_a)) (1 = same shape).

The thesis measured *deflection* shapes at three points, 25 trials each,
normalised to point 3 (appendix B, ``plant.thesis``); :func:`thesis_tables`
gives their mean and spread beside the thesis's theory and this rig's model
(``analysis.modeshapes``), for the same plot.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eigh

from analysis.identify.spectral import FreeSpectrum
from plant.flexarm.model import ArmModel
from plant.rig import FlexArmRig

CURVE_POINTS = 101


def model_modes(m: ArmModel, hub: str) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies Hz (K,), eigenvectors (N+1, K)) of the undamped model, hub ``free`` or ``locked``.

    Eigenvectors are over z = [θ, q₁..q_N] (θ = 0 when locked), scaled so the
    largest |strain| at the gauges is positive.
    """
    n = m.n_modes
    if hub == "free":
        lam, V = eigh(m.KL, m.ML)
        keep = lam > 1e-9 * max(1.0, float(np.max(np.abs(lam))))
        lam, V = lam[keep], V[:, keep]
    else:
        lam, Vq = eigh(m.K, m.Mqq)
        V = np.vstack([np.zeros((1, n)), Vq])
    S = m.C_eps @ V[1:]
    sign = np.sign(S[np.argmax(np.abs(S), axis=0), np.arange(S.shape[1])])
    return np.sqrt(np.maximum(lam, 0.0)) / (2 * math.pi), V * np.where(sign == 0, 1.0, sign)


def match_modes(f_meas: np.ndarray, f_model: np.ndarray) -> list[int | None]:
    """For each measured frequency, the index of the model mode it is (nearest in log f, one-to-one)."""
    out: list[int | None] = [None] * len(f_meas)
    if len(f_model) == 0:
        return out
    d = np.abs(np.log(np.asarray(f_meas)[:, None] / np.asarray(f_model)[None, :]))
    used: set[int] = set()
    for flat in np.argsort(d, axis=None):
        i, j = divmod(int(flat), d.shape[1])
        if out[i] is None and j not in used and d[i, j] < math.log(1.6):
            out[i] = j
            used.add(j)
    return out


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion of two shape vectors (complex allowed)."""
    den = float(np.real(np.vdot(a, a)) * np.real(np.vdot(b, b)))
    return float(abs(np.vdot(a, b)) ** 2 / den) if den > 0 else math.nan


def shapes(spec: FreeSpectrum, m: ArmModel, hub: str, rig: FlexArmRig) -> list[dict]:
    """Measured against model curvature shapes at the gauges, one entry per identified mode.

    Each entry: ``mode`` (1-based, measured order), ``model_mode`` (or None),
    ``f_hz``, ``gauges_m`` (x_k), ``reference_gauge`` (1-based), ``measured``
    (signed ratio), ``measured_sd``, ``phase_deg`` (of C_k / C_ref),
    ``model`` (same normalisation), ``mac``, and ``curve``: the model over
    ``x_m`` as ``curvature`` (normalised like the gauges) and ``deflection``
    (absolute, x θ + u(x), normalised to 1 at the tip).
    """
    f_model, V = model_modes(m, hub)
    f_meas = np.array([md.fit.f_n for md in spec.modes])
    idx = match_modes(f_meas, f_model)
    x_g = np.array(m.gauge_positions)
    x = np.linspace(0.0, m.length, CURVE_POINTS)
    ddphi, phi = m.modes.shape(x, 2), m.modes.shape(x, 0)
    names = list(spec.names)
    gauge_of = [names.index(f"eps{k + 1}") if f"eps{k + 1}" in names else None for k in range(len(x_g))]
    out = []
    for k, md in enumerate(spec.modes):
        C = np.array([md.fit.amplitudes[j] if j is not None else np.nan for j in gauge_of], dtype=complex)
        sd = np.array([md.fit.amplitude_sd[j] if j is not None else np.nan for j in gauge_of])
        j = idx[k]
        model_g = m.C_eps @ V[1:, j] if j is not None else None
        ref = int(np.nanargmax(np.abs(model_g))) if model_g is not None else int(np.nanargmax(np.abs(C)))
        r = C / C[ref]
        r_sd = np.abs(r) * np.sqrt((sd / np.abs(C)) ** 2 + (sd[ref] / abs(C[ref])) ** 2)
        r_sd[ref] = 0.0
        signed = np.sign(np.real(r)) * np.abs(r)
        entry = {"mode": k + 1, "model_mode": None if j is None else j + 1, "f_hz": md.fit.f_n,
                 "gauges_m": x_g, "reference_gauge": ref + 1, "measured": signed, "measured_sd": r_sd,
                 "phase_deg": np.degrees(np.angle(r)), "model": None, "mac": None, "curve": None}
        if j is not None:
            ok = np.isfinite(C)
            entry["model"] = model_g / model_g[ref]
            entry["mac"] = mac(C[ok], model_g[ok])
            curv = 0.5 * m.thickness * (V[1:, j] @ ddphi)
            defl = V[0, j] * x + V[1:, j] @ phi
            entry["curve"] = {"x_m": x, "curvature": curv / model_g[ref],
                              "deflection": defl / defl[-1] if defl[-1] != 0 else defl}
        out.append(entry)
    return out


def thesis_tables(rig: FlexArmRig | None = None) -> list[dict]:
    """The thesis's measured mode-shape tables (25 trials × 3 points): mean, spread, theory, model.

    One entry per table (B01…B14) from ``analysis.modeshapes.compare``
    without the raw trials, plus ``curve`` (``analysis.modeshapes.curve``:
    the continuous theory and, with a rig, model shapes over ξ = x/L).
    These are deflection shapes of the thesis's arms, normalised at
    measuring point 3; the rig's model is evaluated at the same ξ.
    """
    from analysis.modeshapes import all_tables, compare, curve

    out = []
    for name in all_tables():
        row = compare(name, rig)
        row.pop("trials", None)
        row["n_trials"] = 25
        row["curve"] = curve(name, rig, points=51)
        out.append(row)
    return out
