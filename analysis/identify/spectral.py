"""Free vibration: natural frequencies and damping ratios from the strain spectra.

Seed 001 appendix G (the DFT/FFT of a free vibration, with physics-notes §6
F21: e^{−2πi} = 1 and the phase is atan2(Im, Re)) and its straight-line least
squares, applied as a lab does on every new arm:

1. **Segment.** The free vibration starts where the strain energy peaks
   after the last change of the commanded torque (a release after a move),
   or anywhere in the record if the torque never settles (a tap on a hub
   held by a controller). Mean and linear trend are removed.
2. **Spectrum.** x(t) e^{−σ_w t}, σ_w = ln 100 / T (an exponential window,
   standard for decays: the signal is at most 1 % at the end, so truncation
   leaks little), zero-padded 4×. Physical resolution 1/T (T the segment
   length), bin f_s/n_fft.
3. **Peel-off detection.** The strongest line standing 15 dB over the noise
   floor (median of the spectrum / ln 2, per gauge) and within 50 dB of the
   strongest mode is fitted (``decay.fit_mode``: the exact DFT of a damped
   sinusoid, all gauges at once), subtracted in the time domain, and the
   spectrum recomputed. Each mode is then refitted with all the others
   subtracted. (Found by prominence alone, a weaker mode beside a strong,
   lightly damped one hides in its Lorentzian skirt.)
4. **Peak interpolation and half-power bandwidth,** per gauge, on a zoom DFT
   (chirp-z ``zoom_fft``) of the windowed mode with σ_w = max(0, ln 100/T − σ):
   a mode has |X(ω)|² ∝ 1/((ω_n² − ω²)² + 4σ_t²ω²), σ_t = σ + σ_w, so the
   peak (parabola through log|X|²) lies at ω_pk² = ω_n² − σ² − σ_t², and the
   half-power points f₁, f₂ give σ_t = π(f₂ − f₁), ζ_hp = (σ_t − σ_w)/ω_n.
5. **Logarithmic decrement,** per gauge, on the gauge with the other fitted
   modes subtracted (``decay.log_decrement``).

The fit of step 3 is the headline frequency and damping (exact for any
damping, no window approximation); steps 4 and 5 are the textbook estimates,
reported beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.fft import next_fast_len, rfft
from scipy.signal import zoom_fft

from analysis.identify.common import IdentifyError
from analysis.identify.decay import ModeFit, fit_mode, log_decrement

END_FRACTION = 0.01   # the windowed signal at the end of the segment
MIN_SNR_DB = 15.0     # a spectral peak this far above the noise floor is a mode
RANGE_DB = 50.0       # and no further below the strongest mode (harmonics, rounding of a noise-free run)


@dataclass(frozen=True)
class Segment:
    """The free-vibration part of a record: samples [start, stop)."""

    start: int
    stop: int
    t_start: float
    t_end: float
    reason: str


@dataclass(frozen=True, eq=False)
class ChannelMode:
    """One mode as seen in one gauge: the textbook estimates. Hz, 1/s."""

    channel: str
    f_peak: float        # interpolated peak of the windowed spectrum
    sigma_hp: float      # half-power bandwidth decay rate (window decay removed)
    window_decay: float  # σ_w of the spectrum the bandwidth was read from
    snr_db: float        # peak over the noise floor, same window
    decrement: dict      # ``decay.log_decrement`` result


@dataclass(frozen=True, eq=False)
class Mode:
    """One mode: the joint fit over all gauges and each gauge's textbook estimates."""

    fit: ModeFit
    channels: tuple[ChannelMode, ...]

    def best(self) -> ChannelMode:
        """The gauge with the highest SNR."""
        return max(self.channels, key=lambda m: m.snr_db)


@dataclass(frozen=True, eq=False)
class FreeSpectrum:
    """The windowed spectrum of the segment and the modes found in it."""

    segment: Segment
    names: tuple[str, ...]
    f: np.ndarray               # (n_f,) Hz
    X: np.ndarray               # (n_f, c) complex rfft of the windowed channels
    window_decay: float         # σ_w of this (detection) spectrum, 1/s
    window_sum: float           # Σ w (amplitude normalisation)
    noise_var: np.ndarray       # (c,) per-sample white-noise variance of each channel
    peaks: tuple[int, ...]      # indices into f of the modes, ascending frequency
    modes: tuple[Mode, ...]
    resolution_hz: float        # 1/T
    bin_hz: float               # padded bin spacing
    h: float


def free_segment(t: np.ndarray, eps: np.ndarray, torque: np.ndarray | None, min_duration: float = 1.0) -> Segment:
    """Where the free vibration is (see the module docstring, step 1).

    Parameters
    ----------
    t : (n,) s; eps : (n, c) strains; torque : (n,) N m or None
    min_duration : s, the shortest usable segment
    """
    n = len(t)
    h = float(np.median(np.diff(t)))
    need = max(256, int(round(min_duration / h)))
    first, reason = 0, "the torque never settles: from the strain maximum"
    if torque is not None:
        tol = max(1e-12, 1e-6 * float(np.max(np.abs(torque))))
        moved = np.flatnonzero(np.abs(np.diff(torque)) > tol)
        if moved.size == 0:
            reason = "constant torque throughout: from the strain maximum (a tap)"
        elif n - (moved[-1] + 1) >= need:
            first = int(moved[-1] + 1)
            reason = f"after the last torque change (t = {t[first]:.4g} s)"
    e = eps[first:] - np.median(eps[first:], axis=0)
    w = max(1, int(round(0.05 / h)))
    energy = np.convolve(np.sum(e * e, axis=1), np.ones(w) / w, mode="same")
    start = first + int(np.argmax(energy[: max(1, len(energy) - need)]))
    if n - start < need:
        raise IdentifyError("record", f"{(n - start) * h:.3g} s of free vibration",
                            f"free-vibration analysis needs at least {need * h:.3g} s after the excitation")
    return Segment(start, n, float(t[start]), float(t[-1]), reason)


def _prepare(x: np.ndarray) -> np.ndarray:
    """Remove mean and linear trend per column (a static deflection, a gauge offset, a slow drift)."""
    n = x.shape[0]
    s = np.linspace(-1.0, 1.0, n)[:, None]
    x = x - x.mean(axis=0)
    return x - s * (s * x).sum(axis=0) / (s * s).sum()


def _parabola(y: np.ndarray, i: int) -> tuple[float, float]:
    """Vertex offset (bins) and value of the parabola through y[i−1], y[i], y[i+1]."""
    if i <= 0 or i >= len(y) - 1:
        return 0.0, float(y[i])
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2 * b + c
    d = 0.5 * (a - c) / den if den < 0 else 0.0
    return d, float(b - 0.25 * (a - c) * d)


def _half_power(f: np.ndarray, P: np.ndarray, i: int) -> tuple[float, float]:
    """(f₁, f₂) where P falls to half its peak on either side of bin i (nan if outside the grid)."""
    half = 0.5 * P[i]
    j = i
    while j > 0 and P[j] > half:
        j -= 1
    k = i
    while k < len(P) - 1 and P[k] > half:
        k += 1
    if P[j] > half or P[k] > half:
        return math.nan, math.nan
    f1 = f[j] + (half - P[j]) * (f[j + 1] - f[j]) / (P[j + 1] - P[j])
    f2 = f[k - 1] + (P[k - 1] - half) * (f[k] - f[k - 1]) / (P[k - 1] - P[k])
    return float(f1), float(f2)


def _channel_mode(name: str, x: np.ndarray, other: np.ndarray, h: float, fit: ModeFit, gap: float,
                  noise_var: float) -> ChannelMode:
    """Peak, half-power bandwidth and decrement of one fitted mode in one gauge.

    ``other`` (n,) is the sum of the other fitted modes in this gauge: the
    decrement is read from x − other, so its band-pass can be wide and its
    own ring-down stays much faster than the mode's.
    """
    n = fit.length
    T = n * h
    f0, sig = fit.f_damped, fit.sigma
    sw = max(0.0, math.log(1.0 / END_FRACTION) / T - sig)
    w = np.exp(-sw * np.arange(n) * h)
    bw = (sig + sw) / math.pi
    W = min(max(8.0 * bw, 4.0 / T), 0.45 * gap, 0.9 * f0)
    m_pts = int(min(8192, max(512, 40.0 * W / max(bw, 1e-9))))
    fz = np.linspace(f0 - W, f0 + W, m_pts, endpoint=False)
    P = np.abs(zoom_fft(x[:n] * w, [fz[0], f0 + W], m_pts, fs=1.0 / h)) ** 2
    i = int(np.argmax(P))
    d, lp = _parabola(np.log(P), i)
    f_pk = float(fz[i] + d * (fz[1] - fz[0]))
    snr = 10.0 * (lp / math.log(10)) - 10.0 * math.log10(noise_var * float(w @ w))
    f1, f2 = _half_power(fz, P, i) if 0 < i < m_pts - 1 else (math.nan, math.nan)
    lo, hi = f0 / 1.6, min(1.6 * f0, 0.45 / h)
    noise_rms = math.sqrt(noise_var * 2.0 * (hi - lo) * h)
    dec = log_decrement(x - other, h, f0, (lo, hi), noise_rms)
    return ChannelMode(name, f_pk, math.pi * (f2 - f1) - sw, sw, snr, dec)


def free_spectrum(t: np.ndarray, eps: np.ndarray, names: tuple[str, ...], torque: np.ndarray | None = None,
                  fmin: float | None = None, fmax: float | None = None, max_modes: int = 6) -> FreeSpectrum:
    """Find the modes of a free vibration in the strain channels.

    Parameters
    ----------
    t : (n,) s, uniform; eps : (n, c) strains of the channels ``names``
    torque : (n,) commanded torque, N m (locates the release), or None
    fmin, fmax : Hz, search band (default 10/T … 0.45 f_s)
    max_modes : at most this many modes, the strongest

    Raises
    ------
    IdentifyError
        When the segment is too short or no peak stands above the noise.
    """
    seg = free_segment(t, eps, torque)
    h = float(np.median(np.diff(t)))
    x = _prepare(np.asarray(eps[seg.start:seg.stop], dtype=float))
    n, c = x.shape
    T = n * h
    fmin = max(10.0 / T, 0.0 if fmin is None else fmin)
    fmax = min(0.45 / h, math.inf if fmax is None else fmax)
    sw = math.log(1.0 / END_FRACTION) / T
    w = np.exp(-sw * np.arange(n) * h)
    n_fft = next_fast_len(4 * n, real=True)
    f = np.arange(n_fft // 2 + 1) / (n_fft * h)
    band = (f >= fmin) & (f <= fmax)
    if band.sum() < 16:
        raise IdentifyError("fmin, fmax", (fmin, fmax), "the search band holds no spectral lines")
    X = rfft(x * w[:, None], n_fft, axis=0)
    noise_bin = np.median(np.abs(X[band]) ** 2, axis=0) / math.log(2.0)  # median of an exponential = mean · ln 2
    # a floor 120 dB under the signal: a noise-free simulation must not turn rounding into modes
    noise_bin = np.maximum(noise_bin, 1e-12 * np.max(np.abs(X[band]) ** 2, axis=0))
    noise_var = noise_bin / float(w @ w)
    # Peel the modes off one by one, strongest first: fit, subtract, look again. The Lorentzian
    # skirts of a strong, lightly damped mode would otherwise hide a weaker one beside it.
    fits: list[ModeFit] = []
    top = -math.inf
    resid = x.copy()
    free = band.copy()
    for _ in range(3 * max_modes):
        if len(fits) == max_modes:
            break
        P = np.abs(rfft(resid * w[:, None], n_fft, axis=0)) ** 2
        S = 10.0 * np.log10(np.mean(P / np.maximum(noise_bin, 1e-300), axis=1) + 1e-300)
        S[~free] = -np.inf
        i = int(np.argmax(S))
        top = S[i] if not fits else top
        if S[i] < max(MIN_SNR_DB, top - RANGE_DB):
            break
        j = int(np.argmax(P[i] / noise_bin))
        f1, f2 = _half_power(f, P[:, j], i)
        sig0 = max(math.pi * (f2 - f1) - sw, 1e-3) if np.isfinite(f1) else 0.02 * 2 * math.pi * f[i]
        fit = _fit_at(resid, h, float(f[i]), sig0, math.inf, noise_var)
        bw = (fit.sigma if fit is not None else sig0) / math.pi
        free &= np.abs(f - f[i]) > max(3.0 * bw, 3.0 / T)  # never detect this mode twice
        if fit is None or fit.f_damped < max(fmin, 5.0 / (fit.length * h)) or not 1e-4 < fit.zeta < 0.5:
            continue  # no damped oscillation there (a drift, a step, an undamped line)
        if any(abs(fit.f_damped - m.f_damped) < max(3.0 * m.sigma / math.pi, 3.0 / T) for m in fits):
            # what a mode found already leaves behind (a lightly damped mode whose frequency wanders with the
            # hub's rate leaves a broad skirt) converges back onto it: the same mode, not a second one
            continue
        fits.append(fit)
        resid = resid - fit.signal(n, h)
    if not fits:
        S0 = np.mean(np.abs(X) ** 2 / np.maximum(noise_bin, 1e-300), axis=1)
        raise IdentifyError("eps", f"strongest spectral line {10 * np.log10(np.max(S0[band])):.1f} dB above the noise",
                            f"no mode found: a free vibration needs a damped mode {MIN_SNR_DB:g} dB above the noise "
                            f"floor between {fmin:.3g} and {fmax:.3g} Hz")
    fits.sort(key=lambda m: m.f_damped)
    fd = np.array([m.f_damped for m in fits])
    gaps = [float(np.min(np.abs(np.delete(fd, k) - fd[k]))) if len(fd) > 1 else float(fd[k]) for k in range(len(fd))]
    # refine each mode with all the others subtracted, now that the neighbours are known
    recon = [m.signal(n, h) for m in fits]
    total = np.sum(recon, axis=0)
    for k in range(len(fits)):
        other = total - recon[k]
        better = _fit_at(x - other, h, fits[k].f_damped, fits[k].sigma, gaps[k], noise_var,
                         2.0 * float(np.max(np.abs(fits[k].amplitudes))))
        if better is not None:
            fits[k], recon[k] = better, better.signal(n, h)
            total = other + recon[k]
    modes = []
    for k, fit in enumerate(fits):
        other = total - recon[k]
        chans = tuple(_channel_mode(names[j], x[:, j], other[:, j], h, fit, gaps[k], float(noise_var[j]))
                      for j in range(c))
        modes.append(Mode(fit, chans))
    peaks = tuple(int(np.argmin(np.abs(f - m.f_damped))) for m in fits)
    return FreeSpectrum(seg, tuple(names), f, X, sw, float(w.sum()), noise_var, peaks, tuple(modes),
                        1.0 / T, float(f[1]), h)


def _fit_at(x: np.ndarray, h: float, f0: float, sig0: float, gap: float, noise_var: np.ndarray,
            a0: float | None = None) -> ModeFit | None:
    """Fit the mode near f0 on the part of the segment where it stands above the noise.

    ``a0`` is the mode's initial amplitude if known (else a first fit over the
    whole segment measures it): beyond the time its envelope a0 e^{−σt} falls
    under half the noise the samples only add noise.
    """
    n = x.shape[0]
    if a0 is None:
        hw = min(0.45 * gap, 0.5 * f0, max(6 * sig0 / math.pi, 8.0 / (n * h)))
        fit = fit_mode(x, h, f0, sig0, hw, noise_var)
        if fit is None:
            return None
        f0, sig0, a0 = fit.f_damped, fit.sigma, 2.0 * float(np.max(np.abs(fit.amplitudes)))
    else:
        fit = None
    t_noise = math.log(max(a0 / (0.5 * math.sqrt(float(np.min(noise_var)))), 1.0)) / sig0
    length = int(min(n, max(t_noise, 3.0 / sig0, 10.0 / f0) / h))
    if fit is not None and length >= n:
        return fit
    hw = min(0.45 * gap, 0.5 * f0, max(6 * sig0 / math.pi, 8.0 / (length * h)))
    return fit_mode(x, h, f0, sig0, hw, noise_var, length) or fit


def prepared_segment(x: np.ndarray, seg: Segment) -> np.ndarray:
    """Columns of x (n, c) over the segment as analysed (mean and linear trend removed)."""
    return _prepare(np.asarray(x[seg.start:seg.stop], dtype=float))
