"""Decay fits of one mode: the exact damped-sinusoid DFT fit and the logarithmic decrement.

A sampled mode is x_k = C μᵏ + C̄ μ̄ᵏ with μ = e^{(−σ + jω_d)h} (σ the decay
rate, 1/s; ω_d the damped frequency, rad/s; ω_n² = ω_d² + σ², ζ = σ/ω_n;
C the complex amplitude, one per gauge). Over n samples its DFT
X(f) = Σ x_k e^{−j2πfkh} is, exactly,

    X(f) = C g(μ, f) + C̄ g(μ̄, f),    g(μ, f) = (1 − (μ/z)ⁿ)/(1 − μ/z),  z = e^{j2πfh},

whatever the phase and however far the mode has decayed by the end (no
window, no leakage error). :func:`fit_mode` fits it to the zoomed spectra of
all gauges at once — μ shared, C per gauge (the mode shape) plus a
straight-line background per gauge for the skirts of the neighbouring
modes — by variable projection: for each (σ, ω_d) the amplitudes and
backgrounds are a linear least-squares solution, and only (ln σ, f_d) are
iterated. It is the peak interpolation and half-power bandwidth done
without their approximations (the negative-frequency image, truncation).

:func:`log_decrement` is the textbook estimate: ln A of the extrema falls on
a straight line of slope −σ (seed 001 appendix G's least squares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.optimize import least_squares
from scipy.signal import butter, find_peaks, sosfiltfilt, zoom_fft

LD_SNR = 6.0  # extrema used in the decrement fit exceed this multiple of the in-band noise


@dataclass(frozen=True, eq=False)
class ModeFit:
    """One mode fitted jointly in all gauges.

    Attributes
    ----------
    sigma, sigma_sd : decay rate and its standard deviation, 1/s
    f_damped, f_damped_sd : damped frequency ω_d/2π and its sd, Hz
    amplitudes : (c,) complex C per gauge (strain); x_k = 2 Re(C μᵏ)
    amplitude_sd : (c,) sd of each |C|
    length : samples the fit used, from the segment start
    band : (f_lo, f_hi) Hz of the zoom grid
    rms_ratio : residual rms / expected noise rms (≈ 1 when the model holds)
    """

    sigma: float
    sigma_sd: float
    f_damped: float
    f_damped_sd: float
    amplitudes: np.ndarray
    amplitude_sd: np.ndarray
    length: int
    band: tuple[float, float]
    rms_ratio: float

    @property
    def f_n(self) -> float:
        """Undamped natural frequency |λ|/2π, Hz."""
        return math.hypot(self.f_damped, self.sigma / (2 * math.pi))

    @property
    def zeta(self) -> float:
        return self.sigma / (2 * math.pi * self.f_n)

    @property
    def zeta_sd(self) -> float:
        return self.sigma_sd / (2 * math.pi * self.f_n)

    def signal(self, n: int, h: float) -> np.ndarray:
        """The mode's contribution 2 Re(C μᵏ) at k = 0..n−1, (n, c)."""
        e = np.exp((-self.sigma + 2j * math.pi * self.f_damped) * h * np.arange(n))
        return 2.0 * (np.outer(e.real, self.amplitudes.real) - np.outer(e.imag, self.amplitudes.imag))


def _g(mu: complex, z_n: np.ndarray, z_inv: np.ndarray, n: int) -> np.ndarray:
    """Σ_{k<n} (μ/z)ᵏ = (1 − μⁿ z⁻ⁿ)/(1 − μ z⁻¹); z⁻ⁿ is passed in precomputed."""
    return (1.0 - mu ** n * z_n) / (1.0 - mu * z_inv)


def fit_mode(x: np.ndarray, h: float, f0: float, sigma0: float, half_width: float, noise_var: np.ndarray,
             length: int | None = None) -> ModeFit | None:
    """Fit one mode near f0 (Hz) to the prepared segment x (n, c).

    Parameters
    ----------
    x : (n, c) strains from the segment start (mean and trend removed)
    h : sample time, s
    f0, sigma0 : starting damped frequency (Hz) and decay rate (1/s)
    half_width : Hz, half-width of the fitted band around f0 (keep it inside
        the neighbouring modes)
    noise_var : (c,) white-noise variance per sample of each gauge
    length : use the first ``length`` samples (where the mode stands above the noise)

    Returns None if the optimum leaves the band or the decay rate ends at a
    bound (no damped mode there).
    """
    n = x.shape[0] if length is None else min(length, x.shape[0])
    xs = x[:n]
    c = xs.shape[1]
    T = n * h
    df = min(0.5 / T, max(sigma0, 1e-3) / (2 * math.pi) / 6.0)
    m = int(min(1500, max(64, math.ceil(2 * half_width / df))))
    lo, hi = f0 - half_width, f0 + half_width
    f = lo + (hi - lo) * np.arange(m) / m
    X = zoom_fft(xs, [lo, hi], m, fs=1.0 / h, axis=0)          # (m, c)
    # sd of the real (or imaginary) part of one bin's noise, per gauge: residuals become unit-variance
    scale = 1.0 / np.sqrt(np.maximum(noise_var, 1e-300) * n / 2.0)
    z_inv = np.exp(-2j * math.pi * f * h)
    z_n = np.exp(-2j * math.pi * f * h * n)
    u = f - f0
    base = np.column_stack([np.ones(m), 1j * np.ones(m), u, 1j * u])

    def design(p: np.ndarray) -> np.ndarray:
        sigma, fd = math.exp(p[0]), p[1]
        mu = complex(np.exp((-sigma + 2j * math.pi * fd) * h))
        g1, g2 = _g(mu, z_n, z_inv, n), _g(mu.conjugate(), z_n, z_inv, n)
        return np.column_stack([g1 + g2, 1j * (g1 - g2), base])

    B = np.vstack([X.real, X.imag])

    def solve(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        D = design(p)
        A = np.vstack([D.real, D.imag])
        # normal equations on unit-norm columns: 6 unknowns, well conditioned, 10× faster than lstsq
        cn = np.sqrt(np.einsum("ij,ij->j", A, A))
        An = A / cn
        coef = np.linalg.solve(An.T @ An, An.T @ B) / cn[:, None]
        return coef, ((B - A @ coef) * scale[None, :]).ravel()

    p0 = np.array([math.log(max(sigma0, 1e-4)), f0])
    bounds = ([math.log(1e-5), lo], [math.log(2 * math.pi * f0), hi])
    sol = least_squares(lambda p: solve(p)[1], p0, bounds=bounds, x_scale=[1.0, max(df, 1e-6)],
                        xtol=1e-10, ftol=1e-12)
    sigma, fd = math.exp(sol.x[0]), float(sol.x[1])
    if not (lo + 0.02 * half_width < fd < hi - 0.02 * half_width):
        return None
    if not (bounds[0][0] + 0.01 < sol.x[0] < bounds[1][0] - 0.01):
        return None  # a decay rate at its bound: no damped oscillation here (a line, a step, noise)
    coef, r = solve(sol.x)
    ovs = max(1.0, (1.0 / T) / (f[1] - f[0]))    # neighbouring bins of the zoom grid are correlated
    dof = max(1.0, r.size / ovs - sol.x.size - coef.size)
    s2 = float(r @ r) / ovs / dof
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J) * s2 * ovs
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(2, math.nan)
    C = coef[0] + 1j * coef[1]
    D = design(sol.x)
    A = np.vstack([D.real, D.imag])
    try:
        g = np.linalg.inv(A.T @ A)
        amp_sd = np.sqrt(ovs * (g[0, 0] + g[1, 1]) / 2.0) / scale * math.sqrt(max(s2, 1e-300))
    except np.linalg.LinAlgError:
        amp_sd = np.full(c, math.nan)
    return ModeFit(sigma, float(sd[0] * sigma), fd, float(sd[1]), C, amp_sd, n, (lo, hi), math.sqrt(s2))


def log_decrement(x: np.ndarray, h: float, f0: float, band: tuple[float, float], noise_rms: float,
                  order: int = 2) -> dict:
    """Decay rate of one mode from the extrema of the band-passed signal x (n,).

    Returns a dict with ``sigma`` (1/s), ``sigma_ci`` (95 % half-width),
    ``delta`` (per cycle), ``f_damped`` (Hz, from the extrema's times),
    ``t``/``amplitude`` of the extrema used and the line ``c − σt`` at them;
    ``sigma`` is nan when fewer than 6 extrema stand above ``LD_SNR`` × noise.
    The filter's own ring-down (decay ≈ 2π × band width × sin(π/4ᵒʳᵈᵉʳ)) must
    be much faster than σ: ``filter_decay`` says how fast it is.
    """
    lo, hi = band
    out = {"sigma": math.nan, "sigma_ci": math.nan, "delta": math.nan, "f_damped": math.nan,
           "t": np.zeros(0), "amplitude": np.zeros(0), "line": np.zeros(0), "n": 0,
           "filter_decay": 2 * math.pi * (hi - lo) / 2 * math.sin(math.pi / (2 * order))}
    sos = butter(order, [lo, hi], btype="bandpass", fs=1.0 / h, output="sos")
    y = np.abs(sosfiltfilt(sos, x))
    edge = int(math.ceil(2.0 / ((hi - lo) * h)))
    pk, _ = find_peaks(y, distance=max(1, int(0.35 / (f0 * h))))
    pk = pk[(pk > edge) & (pk < len(y) - edge)]
    if pk.size < 6:
        return out
    a, b, c = y[pk - 1], y[pk], y[pk + 1]
    den = a - 2 * b + c
    d = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    amp, tp = b - 0.25 * (a - c) * d, (pk + d) * h
    above = amp > LD_SNR * noise_rms
    if not above.any():
        return out
    i0 = int(np.argmax(above))
    stop = i0 + (int(np.argmin(above[i0:])) if not above[i0:].all() else above[i0:].size)
    amp, tp = amp[i0:stop], tp[i0:stop]
    m = amp.size
    if m < 6:
        return out
    X = np.column_stack([np.ones(m), -tp])
    sw = amp / noise_rms  # √weights: sd(ln A) ≈ noise/A
    coef, *_ = np.linalg.lstsq(X * sw[:, None], np.log(amp) * sw, rcond=None)
    r = (np.log(amp) - X @ coef) * sw
    cov = np.linalg.inv((X * sw[:, None]).T @ (X * sw[:, None])) * float(r @ r) / (m - 2)
    sigma = float(coef[1])
    k = np.round((tp - tp[0]) * 2.0 * f0)  # half-cycle index (one may be lost in the noise)
    slope = np.polyfit(k, tp, 1)[0] if np.ptp(k) > 0 else math.nan
    fd = 0.5 / slope if slope > 0 else math.nan
    out.update(sigma=sigma, sigma_ci=float(stats.t.ppf(0.975, m - 2) * math.sqrt(max(cov[1, 1], 0.0))),
               delta=sigma / fd if fd > 0 else math.nan, f_damped=fd, t=tp, amplitude=amp,
               line=np.exp(X @ coef), n=m)
    return out
