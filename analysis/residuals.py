"""Residual analysis, as MATLAB's ``resid`` and ``compare``: fit, whiteness, failures.

* ``channel_metrics``: NRMSE and fit % per channel (fit % = 100(1 − ‖y − ŷ‖/‖y − ȳ‖)).
* ``correlations``: autocorrelation of each residual channel and its
  cross-correlation with each input, lags ±``max_lag``, with the 99 %
  confidence band ±2.58/√n of a white residual independent of the input.
* ``spectrum``: Welch power spectral density of the residual.
* ``failure_windows``: where the k-step error leaves the noise band — the
  moving RMS of the normalised error over ``width`` s exceeds ``FAIL_RATIO``
  times what noise alone gives.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import welch

CONFIDENCE_Z = 2.576  # 99 %
FAIL_RATIO = 3.0


def channel_metrics(y: np.ndarray, yhat: np.ndarray, names) -> dict:
    """{name: {"nrmse", "fit_percent"}} over the given samples."""
    out = {}
    for j, c in enumerate(names):
        e = y[:, j] - yhat[:, j]
        d = y[:, j] - y[:, j].mean()
        den = float(np.sqrt(d @ d))
        nrmse = float(np.sqrt(e @ e) / den) if den > 0 else float("inf")
        out[c] = {"nrmse": round(nrmse, 6), "fit_percent": round(100.0 * (1.0 - nrmse), 3)}
    return out


def _xcorr(a: np.ndarray, b: np.ndarray, max_lag: int) -> np.ndarray:
    a = a - a.mean()
    b = b - b.mean()
    n = len(a)
    den = np.sqrt((a @ a) * (b @ b))
    if den == 0:
        return np.zeros(2 * max_lag + 1)
    fa = np.fft.rfft(a, 2 * n)
    fb = np.fft.rfft(b, 2 * n)
    full = np.fft.irfft(fa * np.conj(fb), 2 * n)
    lags = np.arange(-max_lag, max_lag + 1)
    return np.array([full[k % (2 * n)] for k in lags]) / den


def correlations(e: np.ndarray, u: np.ndarray, names, inputs, max_lag: int = 50) -> dict:
    """Residual autocorrelations and input cross-correlations with their 99 % band."""
    n = e.shape[0]
    bound = CONFIDENCE_Z / np.sqrt(n)
    lags = np.arange(-max_lag, max_lag + 1)
    auto, cross, summary = {}, {}, {}
    for j, c in enumerate(names):
        r = _xcorr(e[:, j], e[:, j], max_lag)
        auto[c] = r[max_lag:].tolist()
        out_auto = float(np.mean(np.abs(r[max_lag + 1:]) > bound))
        xs = {}
        out_cross = 0.0
        for i, uname in enumerate(inputs):
            x = _xcorr(e[:, j], u[:, i], max_lag)  # corr(e(t), u(t − lag))
            xs[uname] = x.tolist()
            out_cross = max(out_cross, float(np.mean(np.abs(x) > bound)))
        cross[c] = xs
        summary[c] = {"autocorr_outside_band": round(out_auto, 4), "crosscorr_outside_band": round(out_cross, 4),
                      "white": bool(out_auto <= 0.05), "independent_of_input": bool(out_cross <= 0.05)}
    return {"lags": lags.tolist(), "bound": bound, "auto": auto, "cross": cross, "summary": summary}


def spectrum(e: np.ndarray, h: float, names) -> dict:
    nper = int(min(e.shape[0], 2048))
    f, p = welch(e - e.mean(axis=0), fs=1.0 / h, nperseg=nper, axis=0)
    return {"f": f.tolist(), "psd": {c: p[:, j].tolist() for j, c in enumerate(names)}}


def band_ratio(err_norm: np.ndarray, band: np.ndarray, width: float, h: float) -> np.ndarray:
    """(n, c) moving RMS of the normalised error over ``width`` s, over the noise band (1: noise alone).

    err_norm (n, c) errors divided by the channel scale; band (c,) the RMS noise alone would give.
    """
    w = max(3, int(round(width / h)))
    kern = np.ones(w) / w
    return np.column_stack([np.sqrt(np.convolve(err_norm[:, j] ** 2, kern, mode="same")) / max(band[j], 1e-12)
                            for j in range(err_norm.shape[1])])


def failure_windows(t: np.ndarray, err_norm: np.ndarray, band: np.ndarray, names, width: float,
                    h: float, limit: int = 10) -> list[dict]:
    """Intervals where the moving RMS of the normalised error exceeds FAIL_RATIO × the noise band
    (:func:`band_ratio`)."""
    ratio = band_ratio(err_norm, band, width, h)
    bad = ratio > FAIL_RATIO
    anyb = bad.any(axis=1)
    out = []
    i, n = 0, len(t)
    while i < n:
        if not anyb[i]:
            i += 1
            continue
        j = i
        while j < n and anyb[j]:
            j += 1
        seg = slice(i, j)
        chans = [c for k, c in enumerate(names) if bad[seg, k].any()]
        out.append({"t0": float(t[i]), "t1": float(t[j - 1]), "channels": chans,
                    "peak_ratio": round(float(ratio[seg].max()), 2)})
        i = j
    out.sort(key=lambda d: -d["peak_ratio"])
    return out[:limit]
