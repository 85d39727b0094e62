"""Torque sweep or PRBS: the measured frequency response with coherence, and a fitted transfer function.

Welch averaging (Hann window, 50 % overlap, mean removed per segment):
S_uu, S_uy and S_yy are averaged over n_avg segments of n_seg samples, and

    H₁(f) = S_uy / S_uu,    γ²(f) = |S_uy|² / (S_uu S_yy),

for torque → θ̇ and torque → each strain; resolution f_s/n_seg. γ² near 1
means y is linear in u at f and the noise is small; the random error of ln H₁
has variance (1 − γ²)/(2 n_avg γ²) (Bendat & Piersol), the fit's weights.

The fitted structure (``tffit``) is chosen by the Akaike criterion between
the seed's motor structure (amplifier pole, two motor poles, resonance) and
the collocated arm structure (rigid body, a zero pair at each hub-locked
frequency and a pole pair at each hub-free one). The nominal model's
response (linearised arm, (1.10), ZOH) is given beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from analysis.identify.common import IdentifyError
from analysis.identify.tffit import Structure, TfFit, fit_structure
from plant.flexarm.model import ArmModel, discretize, linearize, output_matrix
from plant.motor import MotorParams, motor_poles

TWO_PI = 2.0 * math.pi
MIN_COHERENCE = 0.3
FIT_POINTS = 300


@dataclass(frozen=True, eq=False)
class Spectra:
    f: np.ndarray       # (n_f,) Hz
    Suu: np.ndarray     # (n_f,)
    Suy: np.ndarray     # (n_f, p) complex
    Syy: np.ndarray     # (n_f, p)
    n_avg: int
    n_seg: int
    h: float

    @property
    def H(self) -> np.ndarray:
        """H₁ = S_uy/S_uu, (n_f, p)."""
        return self.Suy / np.maximum(self.Suu, 1e-300)[:, None]

    @property
    def coherence(self) -> np.ndarray:
        """γ² = |S_uy|²/(S_uu S_yy), (n_f, p), in [0, 1]."""
        den = np.maximum(self.Suu[:, None] * self.Syy, 1e-300)
        return np.clip(np.abs(self.Suy) ** 2 / den, 0.0, 1.0)

    @property
    def resolution_hz(self) -> float:
        return 1.0 / (self.n_seg * self.h)


def welch(u: np.ndarray, Y: np.ndarray, h: float, n_seg: int | None = None) -> Spectra:
    """Averaged auto- and cross-spectra of input u (n,) and outputs Y (n, p) (one-sided, unscaled).

    ``n_seg`` defaults to the largest power of two giving at least 4
    segments (≥ 7 averages at 50 % overlap; long segments resolve lightly
    damped modes), but no more than 2¹⁵.
    """
    u = np.asarray(u, float)
    Y = np.asarray(Y, float).reshape(len(u), -1)
    n = len(u)
    if n_seg is None:
        n_seg = int(min(2 ** 15, 2 ** max(6, int(math.log2(max(n // 4, 64))))))
    if n < n_seg or n_seg < 16:
        raise IdentifyError("record", f"{n} samples", f"a frequency response needs at least {max(n_seg, 16)} samples")
    step = n_seg // 2
    starts = np.arange(0, n - n_seg + 1, step)
    w = np.hanning(n_seg)
    idx = starts[:, None] + np.arange(n_seg)[None, :]
    us = u[idx]
    us = (us - us.mean(axis=1, keepdims=True)) * w
    U = np.fft.rfft(us, axis=1)                                  # (k, n_f)
    ys = Y[idx]                                                  # (k, n_seg, p)
    ys = (ys - ys.mean(axis=1, keepdims=True)) * w[None, :, None]
    Yf = np.fft.rfft(ys, axis=1)                                 # (k, n_f, p)
    Suu = np.mean(np.abs(U) ** 2, axis=0)
    Suy = np.mean(np.conj(U)[:, :, None] * Yf, axis=0)
    Syy = np.mean(np.abs(Yf) ** 2, axis=0)
    f = np.fft.rfftfreq(n_seg, h)
    return Spectra(f, Suu, Suy, Syy, len(starts), n_seg, h)


def excited_part(torque: np.ndarray, min_samples: int) -> tuple[int, int]:
    """[start, stop) from the first non-zero command to the end (the response after it still counts)."""
    nz = np.flatnonzero(np.abs(torque) > 1e-12)
    if nz.size == 0:
        raise IdentifyError("torque", 0.0, "the command is zero throughout: there is no input to relate the outputs to")
    start = int(nz[0])
    if len(torque) - start < min_samples:
        raise IdentifyError("record", f"{len(torque) - start} excited samples",
                            f"a sweep needs at least {min_samples} samples after the excitation starts")
    return start, len(torque)


def model_response(m: ArmModel, h: float, f: np.ndarray) -> np.ndarray:
    """The nominal arm's ZOH response torque → [θ, θ̇, ε₁..ε_k] at f, (n_f, 2 + k)."""
    A, B = linearize(m)
    Ad, Bd = discretize(A, B, h)
    C = output_matrix(m)
    z = np.exp(1j * TWO_PI * f * h)
    n = Ad.shape[0]
    M = z[:, None, None] * np.eye(n)[None] - Ad[None]
    ok = np.abs(z - 1.0) > 1e-12
    out = np.full((len(f), C.shape[0]), np.nan + 0j)
    sol = np.linalg.solve(M[ok], np.broadcast_to(Bd, (int(ok.sum()), n, 1)))
    out[ok] = (C[None] @ sol)[:, :, 0]
    return out


def usable(sp: Spectra, col: int, f_hi: float | None = None) -> np.ndarray:
    """Mask of frequencies fit for fitting: excited, coherent, inside (2 resolution, 0.9 Nyquist)."""
    f = sp.f
    top = 0.9 * 0.5 / sp.h if f_hi is None else f_hi
    # excited: within 30 dB of the strongest input line (beyond a chirp's end the ratio is noise)
    return ((f >= 2 * sp.resolution_hz) & (f <= top) & (sp.Suu > 1e-3 * np.max(sp.Suu))
            & (sp.coherence[:, col] >= MIN_COHERENCE))


def _thin(f: np.ndarray, points: int) -> np.ndarray:
    if len(f) <= points:
        return np.arange(len(f))
    return np.unique(np.clip(np.searchsorted(f, np.geomspace(f[0], f[-1], points)), 0, len(f) - 1))


def _arm_starts(f: np.ndarray, H: np.ndarray, coh: np.ndarray, m: ArmModel | None) -> tuple[Structure, list[np.ndarray]]:
    """Arm structure and start from the data, helped by the rig's model.

    Poles: the coherent peaks of |H|·ω (the rigid 1/ω removed) that stand
    10 dB out of their surroundings. Zero of each mode: the dip before its
    peak, else the model's hub-locked frequency below it. 1/J from the
    lowest lines if they lie below the first dip, else the model's J_T.
    """
    g = np.log(np.abs(H) * TWO_PI * f)
    k = max(1, len(f) // 100)
    gs = np.convolve(g, np.ones(2 * k + 1) / (2 * k + 1), mode="same")
    pk, _ = find_peaks(gs, prominence=math.log(3.0))
    pk = [int(i) for i in pk if k < i < len(f) - k and coh[i] >= 0.5][:6]
    locked = np.sort(np.sqrt(np.maximum(np.linalg.eigvalsh(np.linalg.solve(m.Mqq, m.K)), 0.0))) / TWO_PI \
        if m is not None else np.zeros(0)
    p, prev, wp = [0.0, math.log(1e-3), 0.0], 0, 0.0
    for i in pk:
        j = prev + int(np.argmin(gs[prev:i])) if i > prev + 1 else prev
        if gs[j] < min(gs[prev], gs[i]) - math.log(2.0):
            fz = f[j]
        else:
            below = locked[(locked < f[i]) & (locked > (f[pk[pk.index(i) - 1]] if pk.index(i) else 0.0))]
            fz = float(below[-1]) if below.size else f[i] / 1.5
        step = TWO_PI * f[i] - wp
        frac = min(max((TWO_PI * fz - wp) / step, 0.05), 0.95)
        p += [math.log(frac / (1 - frac)), math.log(0.02), math.log(step), math.log(0.02)]
        wp, prev = TWO_PI * f[i], i
        if i == pk[0]:
            first_dip = fz
    if not pk:
        first_dip = math.inf
    low = f < 0.7 * first_dip
    if low.sum() >= 3 or m is None:
        p[0] = float(np.median(g[low][:5])) if low.sum() >= 3 else float(np.median(g[:3]))
    else:
        p[0] = -math.log(m.J_T)
    return Structure("arm", len(pk)), [np.array(p)]


def _motor_starts(f: np.ndarray, H: np.ndarray) -> list[np.ndarray]:
    """Motor starts: the −3 dB corner, the three poles spread above it, the resonance at the bump of |H|f³."""
    a = np.abs(H)
    a0 = float(np.median(a[: max(3, len(f) // 30)]))
    below = np.flatnonzero(a < a0 / math.sqrt(2))
    fc = float(f[below[0]]) if below.size else float(f[-1])
    fr = float(f[np.argmax(a * f**3)])
    starts = []
    for ratios in ((1.0, 3.0, 10.0), (1.0, 2.0, 5.0), (1.0, 6.0, 30.0)):
        w = [math.log(TWO_PI * fc * r) for r in ratios]
        starts.append(np.array([math.log(a0), *w, math.log(TWO_PI * max(fr, fc)), math.log(0.1), 0.0]))
    return starts


def fit_theta_dot(sp: Spectra, col: int, structure: str = "auto", m: ArmModel | None = None,
                  col_theta: int | None = None) -> tuple[TfFit | None, list[TfFit], dict]:
    """Fit torque → θ̇ (column ``col`` of the spectra); returns (chosen, all fitted, what was fitted).

    ``structure``: ``motor``, ``arm`` or ``auto`` (both, the lower Akaike
    criterion wins); ``m`` the rig's arm model, for the arm structure's start.
    With ``col_theta`` (the column of the encoder's rate (θ_k − θ_{k−1})/h),
    each line is taken from whichever of it and the tachometer is more
    coherent there: at low frequency the differenced encoder's noise is far
    below the tachometer's. (The encoder *angle* itself would not do: a free
    hub's angle wanders, and its low-frequency power leaks through the
    window into every line.) The third value holds ``index`` (lines used),
    ``H`` (the measured responses fitted), ``integrate`` (True where that is
    the encoder's) and ``coherence``.
    """
    g_rate = sp.coherence[:, col]
    mask = usable(sp, col)
    use_theta = np.zeros(len(sp.f), bool)
    if col_theta is not None:
        m_theta = usable(sp, col_theta)
        use_theta = m_theta & (~mask | (sp.coherence[:, col_theta] > g_rate))
        mask = mask | m_theta
    if mask.sum() < 12:
        raise IdentifyError("theta_dot", f"{int(mask.sum())} coherent frequencies",
                            f"a transfer-function fit needs at least 12 frequencies with coherence >= {MIN_COHERENCE}")
    idx = np.flatnonzero(mask)
    idx = idx[_thin(sp.f[idx], FIT_POINTS)]
    f = sp.f[idx]
    integ = use_theta[idx]
    H = np.where(integ, sp.H[idx, col_theta if col_theta is not None else col], sp.H[idx, col])
    gam = np.clip(np.where(integ, sp.coherence[idx, col_theta if col_theta is not None else col], g_rate[idx]),
                  0.0, 0.999)
    weight = 2.0 * sp.n_avg * gam / (1.0 - gam)
    H_rate = H  # both are rates (for the starting values)
    low = slice(0, 3)  # the lowest coherent lines: below the first zero of an arm
    fits: list[TfFit] = []
    if structure in ("auto", "motor"):
        s_sign = 1.0 if np.median(np.real(H_rate[low])) >= 0 else -1.0  # a finite DC gain: phase 0° or 180°
        fits.append(fit_structure(Structure("motor"), _motor_starts(f, H_rate), s_sign, sp.h, f, H, weight,
                                  integ=integ))
    if structure in ("auto", "arm"):
        s, starts = _arm_starts(f, H_rate, gam, m)
        prior = {0: (-math.log(m.J_T), 0.5)} if m is not None else None  # J within ~×1.6 of the rig file's
        # positive torque accelerates θ positively (spec §1): the rigid body's gain is positive
        fit = fit_structure(s, starts, 1.0, sp.h, f, H, weight, prior, integ)
        # a mode whose zero sits on its pole explains nothing (a peak of noise): drop it and refit
        keep = [k for k, q in enumerate(s.arm_modes(fit.params)) if abs(q[2] / q[0] - 1.0) > 0.01]
        if len(keep) < s.modes:
            p = fit.params
            wp, out = 0.0, list(p[:3])
            # the interlaced steps are relative to the previous pole: rebuild them for the kept modes
            for q in (s.arm_modes(p)[k] for k in keep):
                step = q[2] - wp
                frac = min(max((q[0] - wp) / step, 1e-4), 1 - 1e-4)
                out += [math.log(frac / (1 - frac)), math.log(q[1]), math.log(step), math.log(q[3])]
                wp = q[2]
            fit = fit_structure(Structure("arm", len(keep)), [np.array(out)], 1.0, sp.h, f, H, weight, prior, integ)
        fits.append(fit)
    best = min(fits, key=lambda t: t.aic) if fits else None
    return best, fits, {"index": idx, "H": H, "integrate": integ, "coherence": gam}


def motor_interpretation(fit: TfFit, nominal: MotorParams | None) -> dict:
    """Which real pole is the amplifier's: the pair whose sum is nearest R/L + b/J is the motor's.

    With the motor pair (r₁, r₂) (rates, 1/s): r₁r₂ = (Rb + K_T K_E)/(LJ), so
    J = (Rb + K_T K_E)/(L r₁ r₂) from the datasheet's R, L, K_T, K_E, b.
    """
    rates = sorted(float(np.exp(v)) for v in fit.params[1:4])
    out: dict = {"real_poles_per_s": rates}
    if nominal is None:
        return out
    p = nominal
    target = p.resistance / p.inductance
    best = min(range(3), key=lambda i: abs(sum(r for j, r in enumerate(rates) if j != i) - target))
    pair = [r for j, r in enumerate(rates) if j != best]
    J = (p.resistance * p.viscous + p.torque_constant * p.back_emf_constant) / (p.inductance * pair[0] * pair[1])
    nom = motor_poles(p)
    out.update(amplifier_pole_per_s=-rates[best], motor_poles_per_s=[-r for r in pair],
               amplifier_time_constant_s=1.0 / rates[best], shaft_inertia=J,
               electrical_rate_check={"measured_sum_per_s": sum(pair), "datasheet_R_over_L_per_s": target},
               nominal_motor_poles_per_s=[float(np.real(v)) for v in nom["motor"]],
               nominal_shaft_inertia=p.inertia)
    return out
