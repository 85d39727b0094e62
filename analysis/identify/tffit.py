"""Transfer functions of a fixed structure fitted to a measured frequency response.

Two structures, each a cascade of first- and second-order sections
(well conditioned at any order, unlike polynomial coefficients):

``motor`` — seed 002 §2: one amplifier pole, two motor poles and the
armature–tachometer resonance,

    G(s) = K · Π_{i=1..3} pᵢ/(s + pᵢ) · Ω²/(s² + 2ζΩs + Ω²) · e^{−sτ}

(the two motor poles are the roots of (Ls + R)(Js + b) + K_T K_E,
physics-notes §8; which real pole is the amplifier's is decided afterwards).

``arm`` — a torque-driven flexible arm, torque → θ̇ (collocated): the rigid
body 1/(J(s + a)) (a = b/J the viscous pole) and per bending mode a pair of
zeros at the hub-*locked* frequency and poles at the hub-*free* one,

    G(s) = (1/J)/(s + a) · Π_m (Ω_pm²/Ω_zm²)(s² + 2ζ_zm Ω_zm s + Ω_zm²)/(s² + 2ζ_pm Ω_pm s + Ω_pm²) · e^{−sτ}.

The model is compared with the data exactly as sampled: the record's command
is held over each sample (zero-order hold) and row k is measured at t_k, so
the discrete response is H(z) = C(zI − A_d)⁻¹B_d (A_d = e^{Ah}), evaluated
through the eigenvalues λ of A: H = Σᵢ (Cvᵢ)(wᵢB)(e^{λᵢh} − 1)/λᵢ / (z − e^{λᵢh}).
The delay τ multiplies by e^{−j2πfτ}.

Fit: minimise Σ_f w_f |ln(G(f)/H(f))|² (log-magnitude in nepers and phase in
radians alike) with w_f = 2 n_avg γ²/(1 − γ²), the inverse variance of ln H
for a Welch estimate of coherence γ² over n_avg averages; parameters are
logarithms of rates (so poles stay stable), by ``scipy.optimize.least_squares``
from a few data-driven starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- sections → response
def _series(sections: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]):
    A, B, C, D = sections[0]
    for A2, B2, C2, D2 in sections[1:]:
        n1, n2 = A.shape[0], A2.shape[0]
        An = np.zeros((n1 + n2, n1 + n2))
        An[:n1, :n1], An[n1:, :n1], An[n1:, n1:] = A, B2 @ C, A2
        B = np.vstack([B, B2 * D])
        C = np.hstack([D2 * C, C2])
        A, D = An, D2 * D
    return A, B, C, D


def low_pass(p: float):
    return np.array([[-p]]), np.array([[p]]), np.array([[1.0]]), 0.0


def rigid(a: float):
    return np.array([[-a]]), np.array([[1.0]]), np.array([[1.0]]), 0.0


def resonance(w: float, z: float):
    return np.array([[0.0, 1.0], [-w * w, -2 * z * w]]), np.array([[0.0], [w * w]]), np.array([[1.0, 0.0]]), 0.0


def mode_pair(wz: float, zz: float, wp: float, zp: float):
    g = wp * wp / (wz * wz)
    A = np.array([[0.0, 1.0], [-wp * wp, -2 * zp * wp]])
    C = np.array([[g * (wz * wz - wp * wp), g * (2 * zz * wz - 2 * zp * wp)]])
    return A, np.array([[0.0], [1.0]]), C, g


def zoh_pz(poles: np.ndarray, zeros: np.ndarray, gain: float, h: float, f: np.ndarray) -> np.ndarray:
    """ZOH response of G(s) = gain Π(s − zⱼ)/Π(s − pᵢ) (strictly proper, distinct poles) at f, (n_f,).

    Partial fractions G = Σ rᵢ/(s − pᵢ), rᵢ = gain Π(pᵢ − zⱼ)/Π_{k≠i}(pᵢ − p_k); each term's
    step-invariant discretisation is rᵢ(e^{pᵢh} − 1)/pᵢ / (z − e^{pᵢh}) (rᵢh/(z − 1) for pᵢ = 0).
    """
    p = np.asarray(poles, complex)
    dp = p[:, None] - p[None, :]
    np.fill_diagonal(dp, 1.0)
    r = gain * np.prod(p[:, None] - np.asarray(zeros, complex)[None, :], axis=1) / np.prod(dp, axis=1)
    mu = np.exp(p * h)
    small = np.abs(p * h) < 1e-8
    g = np.where(small, h * (1 + p * h / 2), (mu - 1) / np.where(small, 1.0, p))
    z = np.exp(1j * TWO_PI * f * h)
    return ((r * g)[None, :] / (z[:, None] - mu[None, :])).sum(axis=1)


def zoh_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, h: float, f: np.ndarray) -> np.ndarray:
    """C(zI − A_d)⁻¹B_d at z = e^{j2πfh} for the ZOH discretisation of (A, B, C), (n_f,) complex."""
    lam, V = np.linalg.eig(A)
    z = np.exp(1j * TWO_PI * f * h)
    if np.linalg.cond(V) < 1e8:
        w = np.linalg.solve(V, B[:, 0].astype(complex))
        c = (C @ V)[0]
        mu = np.exp(lam * h)
        small = np.abs(lam * h) < 1e-8
        g = np.where(small, h * (1 + lam * h / 2), (mu - 1) / np.where(small, 1.0, lam))
        return ((c * w * g)[None, :] / (z[:, None] - mu[None, :])).sum(axis=1)
    n = A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = A, B
    E = expm(aug * h)
    M = z[:, None, None] * np.eye(n)[None] - E[:n, :n][None]
    return (C @ np.linalg.solve(M, np.broadcast_to(E[:n, n:], (len(f), n, 1))))[:, 0, 0]


# --------------------------------------------------------------------------- structures
@dataclass(frozen=True)
class Structure:
    """``motor`` or ``arm`` with ``modes`` bending modes; parameter vector layout below."""

    name: str
    modes: int = 0

    @property
    def n_params(self) -> int:
        return 7 if self.name == "motor" else 3 + 4 * self.modes

    def arm_modes(self, p: np.ndarray) -> list[tuple[float, float, float, float]]:
        """(Ω_z, ζ_z, Ω_p, ζ_p) per mode of the arm structure, rad/s.

        Collocated zeros and poles interlace, Ω_z1 < Ω_p1 < Ω_z2 < Ω_p2 < …
        (a driving-point response); the parameters make that hold by
        construction: Ω_pm = Ω_p(m−1) + e^{dₘ}, Ω_zm = Ω_p(m−1) + s(rₘ) e^{dₘ}
        with s the logistic function, per mode p = [rₘ, ln ζ_zm, dₘ, ln ζ_pm].
        """
        out, wp = [], 0.0
        for m in range(self.modes):
            r, lzz, d, lzp = p[3 + 4 * m: 7 + 4 * m]
            step = math.exp(d)
            wz = wp + step / (1.0 + math.exp(-r))
            wp = wp + step
            out.append((wz, math.exp(lzz), wp, math.exp(lzp)))
        return out

    def sections(self, p: np.ndarray) -> tuple[list, float, float]:
        """(sections, gain, delay) for parameters p."""
        e = np.exp(p)
        if self.name == "motor":
            # p = [ln|K|, ln p1, ln p2, ln p3, ln Ω, ln ζ, τ]; the sign of K is kept outside
            secs = [low_pass(e[1]), low_pass(e[2]), low_pass(e[3]), resonance(e[4], e[5])]
            return secs, e[0], p[6]
        # arm: p = [ln(1/J), ln a, τ, (rₘ, ln ζ_zm, dₘ, ln ζ_pm) per mode] (see arm_modes)
        secs = [rigid(e[1])] + [mode_pair(*q) for q in self.arm_modes(p)]
        return secs, e[0], p[2]

    def pzk(self, p: np.ndarray, tach: bool = True) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(poles, zeros, gain, delay) of G(s) = gain Π(s − z)/Π(s − p) · e^{−sτ}.

        ``tach=False``: as the armature's encoder sees it — the motor structure
        without the armature–tachometer resonance (only the tachometer rings).
        """
        e = np.exp(p)

        def roots(w: float, z: float) -> list[complex]:
            d = complex(z * z - 1.0) ** 0.5
            return [w * (-z + d), w * (-z - d)]

        if self.name == "motor":
            if not tach:
                return np.array([-e[1], -e[2], -e[3]], complex), np.zeros(0, complex), float(e[0] * e[1] * e[2] * e[3]), p[6]
            poles = [-e[1], -e[2], -e[3], *roots(e[4], e[5])]
            return np.array(poles, complex), np.zeros(0, complex), float(e[0] * e[1] * e[2] * e[3] * e[4] ** 2), p[6]
        poles, zeros, gain = [-e[1]], [], e[0]
        for q in self.arm_modes(p):
            zeros += roots(q[0], q[1])
            poles += roots(q[2], q[3])
            gain *= q[2] ** 2 / q[0] ** 2
        return np.array(poles, complex), np.array(zeros, complex), float(gain), p[2]

    def response(self, p: np.ndarray, sign: float, h: float, f: np.ndarray, integrate: bool = False) -> np.ndarray:
        """The sampled (ZOH) response at f, (n_f,) complex.

        ``integrate``: of the encoder's angle, G(s)/s (without the tachometer's
        resonance in the motor structure), instead of the tachometer's rate.
        """
        poles, zeros, gain, tau = self.pzk(p, tach=not integrate)
        if integrate:
            poles = np.append(poles, 0.0)
        # coincident poles (a critically damped pair, two equal rates) make the residues blow up: part them
        d = np.abs(poles[:, None] - poles[None, :])
        if np.count_nonzero(d < 1e-7 * np.maximum(1.0, np.abs(poles))[:, None]) > len(poles):
            for i in range(1, len(poles)):
                while np.any(np.abs(poles[:i] - poles[i]) < 1e-7 * max(1.0, abs(poles[i]))):
                    poles[i] *= 1.0 + 1e-6
        return sign * zoh_pz(poles, zeros, gain, h, f) * np.exp(-1j * TWO_PI * f * tau)

    def bounds(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        wmax = math.log(20 * math.pi / h)
        if self.name == "motor":
            lo = [-50, math.log(1e-3), math.log(1e-3), math.log(1e-3), math.log(1.0), math.log(1e-3), 0.0]
            hi = [50, wmax, wmax, wmax, wmax, math.log(1.0), 5 * h]
        else:
            lo = [-50, math.log(1e-6), 0.0] + [-12.0, math.log(1e-4), math.log(1e-2), math.log(1e-4)] * self.modes
            hi = [50, math.log(1e3), 5 * h] + [12.0, math.log(0.7), wmax, math.log(0.7)] * self.modes
        return np.array(lo, float), np.array(hi, float)

    @property
    def benign_bounds(self) -> tuple[int, ...]:
        """Parameters whose bound is a physical answer (no delay; no viscous friction)."""
        return (6,) if self.name == "motor" else (1, 2)

    def poles_zeros(self, p: np.ndarray) -> tuple[list[dict], list[dict]]:
        """Poles and zeros (s-plane, 1/s) with labels."""
        e = np.exp(p)

        def pair(w: float, z: float, label: str) -> list[dict]:
            re, im = -z * w, w * math.sqrt(max(0.0, 1 - z * z))
            return [{"s": complex(re, s * im), "f_hz": w / TWO_PI, "zeta": z, "label": label} for s in (1, -1)]

        if self.name == "motor":
            real = sorted(e[1:4])
            poles = [{"s": complex(-r, 0.0), "f_hz": r / TWO_PI, "zeta": 1.0, "label": "real"} for r in real]
            return poles + pair(e[4], e[5], "armature-tachometer resonance"), []
        poles = [{"s": complex(-e[1], 0.0), "f_hz": e[1] / TWO_PI, "zeta": 1.0, "label": "rigid body (viscous)"}]
        zeros = []
        for m, q in enumerate(self.arm_modes(p)):
            zeros += pair(q[0], q[1], f"mode {m + 1}, hub locked")
            poles += pair(q[2], q[3], f"mode {m + 1}, hub free")
        return poles, zeros


# --------------------------------------------------------------------------- fitting
@dataclass(frozen=True, eq=False)
class TfFit:
    structure: Structure
    params: np.ndarray
    params_sd: np.ndarray
    sign: float
    cost: float        # Σ w |ln(G/H)|² at the optimum
    n_freq: int
    at_bounds: tuple[int, ...]

    @property
    def aic(self) -> float:
        """n ln(cost/n) + 2k: lower is better (compares structures on the same data)."""
        return 2 * self.n_freq * math.log(max(self.cost, 1e-300) / (2 * self.n_freq)) + 2 * self.structure.n_params


def _residual(s: Structure, sign: float, h: float, f: np.ndarray, H: np.ndarray, sw: np.ndarray,
              prior: dict[int, tuple[float, float]], integ: np.ndarray | None):
    keys = np.array(sorted(prior), int)
    mean = np.array([prior[k][0] for k in keys])
    sd = np.array([prior[k][1] for k in keys])
    integ = np.zeros(len(f), bool) if integ is None else np.asarray(integ, bool)

    def r(p: np.ndarray) -> np.ndarray:
        G = np.empty(len(f), complex)
        G[~integ] = s.response(p, sign, h, f[~integ])
        if integ.any():
            fi = f[integ]
            G[integ] = s.response(p, sign, h, fi, integrate=True) * (1 - np.exp(-1j * TWO_PI * fi * h)) / h
        e = np.log(np.where(G == 0, 1e-300, G) / H)  # ln|G/H| + j∠(G/H): the ratio's phase, never wrapped
        return np.concatenate([sw * e.real, sw * e.imag, (p[keys] - mean) / sd])
    return r


def fit_structure(s: Structure, starts: list[np.ndarray], sign: float, h: float, f: np.ndarray,
                  H: np.ndarray, weight: np.ndarray, prior: dict[int, tuple[float, float]] | None = None,
                  integ: np.ndarray | None = None) -> TfFit:
    """Best of the local fits from ``starts`` (parameter vectors in the layout of ``s``).

    ``prior`` maps a parameter index to (mean, sd): a weak Gaussian prior
    (e.g. ln(1/J) from the rig file) that only matters where the data say
    nothing — a rigid-body inertia with no coherent line below the first zero.
    ``integ`` (n_f,) marks lines where H is the response of the encoder's
    rate (θ_k − θ_{k−1})/h rather than the tachometer's: compared with
    G_θ(z)(1 − z⁻¹)/h there, G_θ the ZOH response of G(s)/s.
    """
    lo, hi = s.bounds(h)
    sw = np.sqrt(weight)
    fun = _residual(s, sign, h, f, H, sw, prior or {}, integ)
    best = None
    for p0 in starts:
        p0 = np.clip(np.asarray(p0, float), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        try:
            sol = least_squares(fun, p0, bounds=(lo, hi), x_scale="jac", max_nfev=100)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        raise ValueError("no start converged")
    cost = 2.0 * best.cost
    dof = max(1, best.fun.size - s.n_params)
    try:
        cov = np.linalg.pinv(best.jac.T @ best.jac) * cost / dof
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(s.n_params, math.nan)
    span = hi - lo
    at = tuple(int(i) for i in np.flatnonzero((best.x - lo < 1e-3 * span) | (hi - best.x < 1e-3 * span))
               if i not in s.benign_bounds)
    return TfFit(s, best.x, sd, sign, cost, len(f), at)
