"""Compare identified quantities with the rig file's model and propose rig-file corrections.

Each identified quantity is an :class:`Observation` with a standard deviation:
a hub-free or hub-locked natural frequency of a model mode, or the rigid
inertia J_T. The rig file predicts each one *exactly* — the frequencies are
the roots of the continuum's frequency equation with hub inertia, tip mass
and tip inertia, hub free or locked (``plant.flexarm.exact``, physics-notes
(2.3)–(2.4)), not an assumed-modes model's Ritz values, whose truncation
error (+2.3 % on the second hub-free mode with 2 clamped-free modes) would
otherwise be proposed as a rig correction; J_T is (1.5) — and the misfit is

    χ² = Σ ((prediction − measured)/σ)²,  σ² = sd² + (floor · measured)²,

the floor (0.2 % for frequencies, 1 % for J_T) standing for what neither the
estimate nor the model is good to. When χ² exceeds what noise explains, each
candidate set of rig keys (one key, then pairs with the two best single keys)
is fitted by least squares in
log space (``scipy.optimize.least_squares``) and the candidates are ranked by
the Akaike criterion χ² + 2k. The best are proposed as dotted-key updates for
``plant.rig.with_values``, each saying what it explains, e.g.
"tip.mass 0.1 → 0.13 kg explains f1 (hub locked) 2.08 → 1.93 Hz
(measured 1.93 ± 0.01 Hz)". Keys that trade off against each other in
these observations (J_T alone cannot tell hub inertia from tip mass) are
listed as alternatives, with the experiment that would separate them.

Physics the rig file has no key for — damping, friction — is returned as
effects in the analysis engine's form (``modal_damping:ratio=…``), fitted
the same way: the one modal damping ratio of the simulator
(``plant.effects.modal_damping``, defined on the released modes) whose
damped linear model reproduces the measured damping of the system's modes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations
from typing import Callable

import numpy as np
from scipy.linalg import eigvals
from scipy.optimize import least_squares, minimize_scalar

from plant.effects.modal_damping import classical_damping_matrix, modal_damping_matrix
from plant.errors import InputError
from plant.flexarm.model import ArmModel, arm_model
from plant.rig import FlexArmRig, with_values

#: rig keys a correction may change, with their units
KEYS = {"tip.mass": "kg", "hub.inertia": "kg m^2", "arm.youngs_modulus": "Pa", "arm.density": "kg/m^3",
        "tip.inertia": "kg m^2"}
FLOOR = {"f_free": 2e-3, "f_locked": 2e-3, "J_T": 1e-2}
SEPARATE = {"J_T": "a free vibration (hub free and hub locked)", "f_free": "a slow torque ramp (J_T)",
            "f_locked": "a free vibration with the hub free, or a ramp"}


@dataclass(frozen=True)
class Observation:
    """One identified quantity. ``kind``: f_free | f_locked (Hz, model mode ``mode``, 1-based) | J_T (kg m²)."""

    kind: str
    value: float
    sd: float
    mode: int = 0
    source: str = ""

    @property
    def label(self) -> str:
        if self.kind == "J_T":
            return "J_T"
        return f"f{self.mode} (hub {'free' if self.kind == 'f_free' else 'locked'})"

    @property
    def unit(self) -> str:
        return "kg m^2" if self.kind == "J_T" else "Hz"

    @property
    def sigma(self) -> float:
        sd = self.sd if np.isfinite(self.sd) else 0.0
        return math.hypot(sd, FLOOR[self.kind] * abs(self.value))


def free_frequencies(m: ArmModel) -> np.ndarray:
    """Hub-free flexible frequencies, Hz (eigenvalues of (K_L, M_L))."""
    lam = np.sort(np.real(eigvals(m.KL, m.ML)))
    lam = lam[lam > 1e-9 * max(1.0, float(np.max(np.abs(lam))))]
    return np.sqrt(lam) / (2 * math.pi)


def locked_frequencies(m: ArmModel) -> np.ndarray:
    """Hub-locked frequencies, Hz (eigenvalues of (K, M_qq))."""
    return np.sqrt(np.maximum(np.sort(np.real(eigvals(m.K, m.Mqq))), 0.0)) / (2 * math.pi)


def exact_frequencies(rig: FlexArmRig, n: int, hub: str) -> np.ndarray:
    """The continuum's first ``n`` flexible frequencies, Hz, hub ``free`` or ``locked``.

    The roots of the frequency equation with hub inertia, tip mass and tip
    inertia (``plant.flexarm.exact``): the reference the corrections are fitted
    against, so that the truncation of an assumed-modes basis is never read as
    a wrong rig file.
    """
    from plant.flexarm.exact import exact_frequencies_hz

    return exact_frequencies_hz(rig, max(1, n), "free" if hub == "free" else "locked")


def predict(rig: FlexArmRig, obs: list[Observation], m: ArmModel | None = None) -> np.ndarray:
    """The rig file's exact value of each observation: frequencies from the frequency equation, J_T of (1.5).

    ``m`` is not used (kept for callers that pass the nominal model): the
    prediction is the continuum's, converged in the number of modes.
    """
    del m
    n = max([o.mode for o in obs if o.kind != "J_T"] or [0])
    ff = exact_frequencies(rig, n, "free") if any(o.kind == "f_free" for o in obs) else np.zeros(0)
    fl = exact_frequencies(rig, n, "locked") if any(o.kind == "f_locked" for o in obs) else np.zeros(0)
    a, L = rig.arm, rig.arm.length
    J_T = rig.hub.inertia + a.rho_a * L**3 / 3 + rig.tip.mass * L**2 + rig.tip.inertia
    out = []
    for o in obs:
        if o.kind == "J_T":
            out.append(J_T)
        else:
            f = ff if o.kind == "f_free" else fl
            out.append(f[o.mode - 1] if 1 <= o.mode <= len(f) else math.nan)
    return np.array(out, float)


def nominal_values(rig: FlexArmRig, obs: list[Observation]) -> np.ndarray:
    """The nominal assumed-modes model's value of each observation (nan beyond its modes), to show beside the exact."""
    m = arm_model(rig)
    ff, fl = free_frequencies(m), locked_frequencies(m)
    out = []
    for o in obs:
        if o.kind == "J_T":
            out.append(m.J_T)
        else:
            f = ff if o.kind == "f_free" else fl
            out.append(f[o.mode - 1] if 1 <= o.mode <= len(f) else math.nan)
    return np.array(out, float)


def chi2(pred: np.ndarray, obs: list[Observation]) -> float:
    r = [(p - o.value) / o.sigma for p, o in zip(pred, obs) if np.isfinite(p)]
    return float(np.sum(np.square(r))) if r else math.nan


def _fit_keys(rig: FlexArmRig, keys: tuple[str, ...], obs: list[Observation],
              evaluate: Callable[[FlexArmRig], np.ndarray]) -> dict | None:
    x0 = np.array([_value(rig, k) for k in keys])
    if np.any(x0 <= 0):
        x0 = np.where(x0 <= 0, [1e-3 * _scale(rig, k) for k in keys], x0)
    sig = np.array([o.sigma for o in obs])
    val = np.array([o.value for o in obs])

    def resid(z: np.ndarray) -> np.ndarray:
        try:
            p = evaluate(with_values(rig, dict(zip(keys, (x0 * np.exp(z)).tolist()))))
        except InputError:
            return np.full(len(obs), 1e6)
        return np.where(np.isfinite(p), (p - val) / sig, 0.0)

    try:
        sol = least_squares(resid, np.zeros(len(keys)), bounds=(np.log(0.1), np.log(10.0)), diff_step=1e-4,
                            max_nfev=30)
    except (ValueError, np.linalg.LinAlgError):
        return None
    x = x0 * np.exp(sol.x)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac)
        sd = x * np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(len(keys), math.nan)
    return {"keys": keys, "values": x, "sd": sd, "chi2": float(2 * sol.cost)}


def _value(rig: FlexArmRig, key: str) -> float:
    sec, _, k = key.partition(".")
    return float(getattr(getattr(rig, "arm" if sec == "arm" else sec), k))


def _scale(rig: FlexArmRig, key: str) -> float:
    return {"tip.mass": rig.arm.mass, "tip.inertia": rig.arm.mass * rig.arm.length**2}.get(key, 1.0)


def _round(x: float, sd: float) -> float:
    """x to two significant digits of its sd (at least 3 significant digits)."""
    if not np.isfinite(sd) or sd <= 0:
        return float(f"{x:.4g}")
    digits = max(3, int(math.floor(math.log10(abs(x)))) - int(math.floor(math.log10(sd))) + 2) if x else 3
    return float(f"{x:.{digits}g}")


def propose(rig: FlexArmRig, obs: list[Observation], max_keys: int = 2, top: int = 3) -> dict:
    """Rig-file corrections explaining the observations (see the module docstring).

    Returns ``{"chi2_nominal", "dof", "consistent", "proposals": [...], "note"}``;
    each proposal has ``updates`` (dotted key → value, for ``with_values``),
    ``from``, ``sd``, ``chi2``, ``aic``, ``explains`` (per observation: label,
    unit, measured, sd, before, after) and ``text``.
    """
    obs = [o for o in obs if np.isfinite(o.value)]
    cache: dict[str, np.ndarray] = {}

    def evaluate(r: FlexArmRig) -> np.ndarray:
        key = repr(tuple(_value(r, k) for k in KEYS))
        if key not in cache:
            cache[key] = predict(r, obs)
        return cache[key]

    before = evaluate(rig)
    c0 = chi2(before, obs)
    n = int(np.sum(np.isfinite(before)))
    out = {"chi2_nominal": c0, "dof": n, "consistent": True, "proposals": [], "note": ""}
    if n == 0:
        out["note"] = "no identified quantity the rig file's model predicts"
        return out
    limit = n + 3.0 * math.sqrt(2.0 * n)  # χ² of n unit normals rarely exceeds this
    if c0 <= limit:
        out["note"] = f"the rig file explains the measurements (χ² = {c0:.3g} for {n} quantities)"
        return out
    out["consistent"] = False
    cands = []
    for keys in [(k,) for k in KEYS]:
        res = _fit_keys(rig, keys, obs, evaluate)
        if res is not None:
            res["aic"] = res["chi2"] + 2 * len(keys)
            cands.append(res)
    if max_keys >= 2 and n >= 2 and cands and min(c["chi2"] for c in cands) > limit:
        # no single key explains everything: pairs with the best single keys (the others only overfit)
        lead = [c["keys"][0] for c in sorted(cands, key=lambda c: c["chi2"])[:2]]
        for keys in combinations(KEYS, 2):
            if keys[0] in lead or keys[1] in lead:
                res = _fit_keys(rig, keys, obs, evaluate)
                if res is not None:
                    res["aic"] = res["chi2"] + 2 * len(keys)
                    cands.append(res)
    cands.sort(key=lambda c: c["aic"])
    for c in cands[:top]:
        upd = {k: _round(v, s) for k, v, s in zip(c["keys"], c["values"], c["sd"])}
        after = evaluate(with_values(rig, upd))
        explains = [{"label": o.label, "unit": o.unit, "measured": o.value, "sd": o.sd, "before": b, "after": a}
                    for o, b, a in zip(obs, before, after)]
        changes = ", ".join(f"{k} {_value(rig, k):.4g} → {v:.4g} {KEYS[k]}" for k, v in upd.items())
        worst = max(range(len(obs)), key=lambda i: abs(before[i] - obs[i].value) / obs[i].sigma
                    if np.isfinite(before[i]) else -1)
        o = obs[worst]
        text = (f"{changes} explains {o.label} {before[worst]:.4g} → {after[worst]:.4g} {o.unit} "
                f"(measured {o.value:.4g} ± {o.sigma:.2g} {o.unit}); χ² {c0:.3g} → {c['chi2']:.3g}")
        out["proposals"].append({"updates": upd, "from": {k: _value(rig, k) for k in upd},
                                 "sd": dict(zip(c["keys"], c["sd"].tolist())), "chi2": c["chi2"], "aic": c["aic"],
                                 "explains": explains, "text": text})
    if len(out["proposals"]) > 1 and out["proposals"][1]["aic"] - out["proposals"][0]["aic"] < 2.0:
        kinds = sorted({o.kind for o in obs})
        more = "; ".join(SEPARATE[k] for k in kinds if k in SEPARATE)
        out["note"] = (f"the first proposals explain the data about equally well; to tell them apart, "
                       f"add {more}")
    return out


# --------------------------------------------------------------------------- effects
def system_modes(m: ArmModel, ratio: float, hub: str, law: str = "modal") -> tuple[np.ndarray, np.ndarray]:
    """(f_n Hz, ζ) of the damped linear arm with the simulator's modal damping ``ratio`` (``law``: the
    rig's ``arm.damping_law``)."""
    # ζ = ratio on the modes of the arm as it is run: released (hub free), or braked, where the simulator's
    # heavy hub makes the clamped-free modes the released ones
    if hub == "free":
        M, K, Dz = m.ML, m.KL, modal_damping_matrix(m.ML, m.KL, ratio, law)
    else:
        M, K, Dz = m.Mqq, m.K, classical_damping_matrix(m.Mqq, m.K, ratio, law=law)
    k = M.shape[0]
    Mi = np.linalg.inv(M)
    A = np.block([[np.zeros((k, k)), np.eye(k)], [-Mi @ K, -Mi @ Dz]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 1e-6]
    lam = lam[np.argsort(np.abs(lam))]
    return np.abs(lam) / (2 * math.pi), -lam.real / np.abs(lam)


def damping_effect(m: ArmModel, hub: str, modes: list[int], zetas: list[float], law: str = "modal") -> dict | None:
    """The modal damping ratio reproducing the measured ζ of the given model modes (1-based), least squares in ln ζ."""
    pairs = [(k, z) for k, z in zip(modes, zetas) if k is not None and np.isfinite(z) and z > 0]
    if not pairs:
        return None

    def cost(lr: float) -> float:
        _, zs = system_modes(m, math.exp(lr), hub, law)
        return sum((math.log(zs[k - 1]) - math.log(z)) ** 2 for k, z in pairs if k <= len(zs))

    sol = minimize_scalar(cost, bounds=(math.log(1e-5), math.log(0.3)), method="bounded",
                          options={"xatol": 1e-4})
    ratio = math.exp(sol.x)
    _, zs = system_modes(m, ratio, hub, law)
    return {"effect": f"modal_damping:ratio={ratio:.3g}", "id": "modal_damping", "params": {"ratio": ratio},
            "reproduces": [{"mode": k, "measured": z, "model": float(zs[k - 1])} for k, z in pairs if k <= len(zs)],
            "text": (f"modal damping ratio {ratio:.3g} on the released modes (the simulator's modal_damping) "
                     f"gives the measured damping of the {'hub-free' if hub == 'free' else 'hub-locked'} modes")}
