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


def peaks(x: np.ndarray, h: float, fmin: float, count: int = 3, fmax: float | None = None) -> list[float]:
    """The ``count`` most prominent spectral peaks of x (n,) in [fmin, fmax] Hz, finely resolved.

    A Hann-windowed periodogram of the whole record (resolution 1/T) with
    quadratic interpolation of each peak: a lightly damped mode's frequency to
    a small fraction of a bin, which matters when a mode rings through tens of
    cycles in every prediction window. Peaks are ranked by how far they stand
    above the spectrum around them (the median of log P within ±8 % in
    frequency), not by height: a residual whose power rises towards Nyquist
    (the tachometer's noise fed back through a stiff loop) would otherwise give
    its top bins every time. The peaks returned are at least 5 % apart.
    """
    x = np.asarray(x, float).ravel()
    x = x - x.mean()
    n = len(x)
    P = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, h)
    lp = np.log(P + 1e-300)
    fmax = 0.45 / h if fmax is None else fmax
    df = f[1] - f[0]
    cand = [i for i in range(2, len(P) - 2) if fmin <= f[i] <= fmax and P[i] >= P[i - 1] and P[i] >= P[i + 1]
            and P[i] >= P[i - 2] and P[i] >= P[i + 2]]

    def prominence(i: int) -> float:
        w = max(4, int(0.08 * f[i] / df))
        return float(lp[i] - np.median(lp[max(1, i - w):i + w + 1]))

    cand.sort(key=lambda i: -prominence(i))
    out: list[float] = []
    for i in cand:
        if len(out) == count:
            break
        a, b, c = lp[i - 1], lp[i], lp[i + 1]
        den = a - 2 * b + c
        d = 0.5 * (a - c) / den if den != 0 else 0.0
        fi = float(f[i] + d * df)
        if all(abs(fi - g) > 0.05 * g for g in out):
            out.append(fi)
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
