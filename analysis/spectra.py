"""Spectral helpers for signatures: mode frequencies, band fractions, peaks, lags."""

from __future__ import annotations

import numpy as np
from scipy.signal import welch

from plant.flexarm.model import system_frequencies_hz


def mode_frequencies(family) -> np.ndarray:
    """Hub-free flexible-mode frequencies of the family's nominal model, Hz."""
    return system_frequencies_hz(family.plant(family.truth([])).model)


def _psd(x: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.atleast_2d(x.T).T if x.ndim == 1 else x
    nper = int(min(x.shape[0], max(256, 2 ** int(np.log2(max(x.shape[0] // 8, 256))))))
    f, p = welch(x - x.mean(axis=0), fs=1.0 / h, nperseg=nper, axis=0)
    return f, p if p.ndim == 1 else p.sum(axis=1)


def band_fraction(x: np.ndarray, h: float, freqs, rel_width: float = 0.08) -> float:
    """Fraction of the power of x (n, c) within ±rel_width of any of ``freqs``."""
    f, p = _psd(x, h)
    mask = np.zeros_like(f, bool)
    for fc in freqs:
        mask |= np.abs(f - fc) <= rel_width * fc + (f[1] - f[0])
    tot = p[1:].sum()
    return float(p[mask].sum() / tot) if tot > 0 else 0.0


def peak_frequency(x: np.ndarray, h: float, fmin: float = 0.5) -> float:
    """Frequency of the largest spectral peak of x above ``fmin`` Hz."""
    f, p = _psd(x, h)
    sel = f >= fmin
    return float(f[sel][np.argmax(p[sel])]) if sel.any() else float("nan")


def peaks(x: np.ndarray, h: float, fmin: float, count: int = 3) -> list[float]:
    """The ``count`` largest spectral peaks of x (n,) above ``fmin`` Hz, finely resolved.

    A Hann-windowed periodogram of the whole record (resolution 1/T) with
    quadratic interpolation of each peak: a lightly damped mode's frequency to
    a small fraction of a bin, which matters when a mode rings through tens of
    cycles in every prediction window.
    """
    x = np.asarray(x, float).ravel()
    x = x - x.mean()
    n = len(x)
    P = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, h)
    lp = np.log(P + 1e-300)
    cand = [i for i in range(2, len(P) - 2) if f[i] >= fmin and P[i] >= P[i - 1] and P[i] >= P[i + 1]
            and P[i] >= P[i - 2] and P[i] >= P[i + 2]]
    cand.sort(key=lambda i: -P[i])
    out = []
    for i in cand[:count]:
        a, b, c = lp[i - 1], lp[i], lp[i + 1]
        den = a - 2 * b + c
        d = 0.5 * (a - c) / den if den != 0 else 0.0
        out.append(float(f[i] + d * (f[1] - f[0])))
    return out


def lag_estimate(ctx) -> dict:
    """Time by which the measurement lags the prediction, s (least squares on e ≈ −d·dŷ/dt)."""
    fam, data, ev = ctx.family, ctx.data, ctx.nominal
    b = fam.burn
    yp = ev.pred[b:] / data.scale
    e = (data.Y[b:] - ev.pred[b:]) / data.scale
    dy = np.gradient(yp, data.h, axis=0)
    # window restarts make the prediction jump: drop those samples
    k = fam.horizon
    idx = np.arange(yp.shape[0])
    ok = (idx % k != 0) & ((idx + 1) % k != 0)
    num = float(np.sum(e[ok] * dy[ok]))
    den = float(np.sum(dy[ok] ** 2))
    return {"lag_s": -num / den if den > 0 else 0.0}
