"""The design guard: are these gains stable for every hub the rig has been?

A rig's hub inertia is what identification corrects most often (a braked or
a re-fitted hub, another motor), and a rate gain tuned on one hub can
destabilise a lighter one: on a body of inertia J sampled every h with a
zero-order hold, rate feedback u = −k_d·θ̇ gives θ̇⁺ = (1 − k_d·h/J)·θ̇, stable
only for k_d < 2·J/h. For the flexible arm J is the inertia the motor feels
within one sample, J_eff = h / B[θ̇] (the ZOH one-step rate per N m, on the beam
converged up to the sampling rate: :func:`effective_inertia`),
much less than the total rigid inertia J_T once the beam lags the hub.

:func:`check_robust` evaluates the closed loop of a controller's gains on the
rig with each hub inertia of a range (the rig versions': ``server`` passes the
lightest and heaviest) and refuses gains that are unstable on any of them,
with the bound in words. The closed loops are exact on the linear design
model of each variant plant, with the controller's estimator still built on
its own (nominal) model: the mismatch is the point.

What it does not judge: spillover into the modes the design model leaves out.
On the undamped converged beam (modes up to the Nyquist rate) the default LQR's
largest |λ| is 1.00027 from 4 modes on, and a PD's reaches 1.00005 with 9; the
nominal model carries no structural damping, and a real beam's (ζ of 0.5–2 %)
decides those modes. The guard does not guess it: the rate-gain bound, which
holds whatever the damping, is the part of that physics it enforces.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from typing import Any, Iterable

import numpy as np

from controllers.armmodel import arm_design_model
from controllers.base import Controller, GainError
from plant.flexarm.model import arm_model, discretize, linearize
from plant.rig import FlexArmRig


def with_hub_inertia(rig: FlexArmRig, inertia: float) -> FlexArmRig:
    """The rig with another hub inertia (kg m²), everything else as it is."""
    return replace(rig, hub=replace(rig.hub, inertia=float(inertia)))


@lru_cache(maxsize=32)
def effective_inertia(rig: FlexArmRig, max_modes: int = 16) -> float:
    """J_eff = h / B[θ̇], kg m²: the inertia a torque meets within one sample (ZOH).

    Computed on the beam with every mode below the Nyquist frequency 1/(2h)
    and none above: a mode the sampling cannot resolve only aliases into the
    one-step response (its phase at t = h), while the modes below converge it.
    A truncated model overstates J_eff (on the default rig the 2-mode model
    gives 0.00344 kg m², the six modes below 500 Hz 0.00255: its hub 0.0025 plus
    the beam next to it), and so would pass rate gains that the real beam's
    higher modes turn unstable. A beam with no mode below Nyquist is a rigid
    body: J_eff = J_T.
    """
    h = rig.sampling.period
    J = None
    for N in range(1, max_modes + 1):
        m = arm_model(replace(rig, model=replace(rig.model, modes=N)))
        Ac, Bc = linearize(m)
        if np.max(np.abs(np.linalg.eigvals(Ac).imag)) / (2.0 * np.pi) > 0.5 / h:
            break
        _, B = discretize(Ac, Bc, h)
        J = float(h / B[N + 1, 0])
    return float(m.ML[0, 0]) if J is None else J


def raw_measurement_map(rig: FlexArmRig) -> np.ndarray:
    """y = C_y x for the driver's y = [θ, θ̇, ε₁..ε_k] (2 + k, n), on this rig's modal states."""
    dm = arm_design_model(rig)
    N, n = dm.n_modes, dm.n
    C_eps = np.asarray(arm_model(rig).C_eps)
    Cy = np.zeros((2 + C_eps.shape[0], n))
    Cy[0, 0] = 1.0
    Cy[1, N + 1] = 1.0
    Cy[2:, 1:N + 1] = C_eps
    return Cy


def mismatched_closed_loop_eigs(Ap: np.ndarray, Bp: np.ndarray, Cp: np.ndarray, A: np.ndarray, B: np.ndarray,
                                C: np.ndarray, K: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Eigenvalues of a true plant (Ap, Bp; the controller's z = Cp x_p) under a
    filter-form estimator and u = −K x̂(k|k) designed on (A, B, C).

    States [x_p, x̂(k|k−1)]; with s = x̂(k|k) = M Cp x_p + (I − MC) x̂::

        x_p⁺ = Ap x_p − Bp K s,   x̂⁺ = (A − BK) s

    With the plant equal to the model this is ``controllers.lqr.closed_loop_eigs``.
    """
    n_p, n = Ap.shape[0], A.shape[0]
    S = np.hstack([M @ Cp, np.eye(n) - M @ C])          # s = S [x_p; x̂]
    top = np.hstack([Ap, np.zeros((n_p, n))]) - Bp @ K @ S
    bottom = (A - B @ K) @ S
    return np.linalg.eigvals(np.vstack([top, bottom]))


def closed_loop_on(ctl: Controller, plant_rig: FlexArmRig) -> np.ndarray | None:
    """Closed-loop eigenvalues of ``ctl``'s gains on ``plant_rig`` (None: this controller is not checked)."""
    from controllers.lqg import ArmLqg
    from controllers.pd import ArmPd

    if isinstance(ctl, ArmPd):
        return ArmPd(plant_rig, ctl.kp, ctl.kd, ctl.ki)._eigs(ctl.kp, ctl.kd, ctl.ki)
    if isinstance(ctl, ArmLqg):
        K = np.atleast_2d(np.asarray(ctl.design.K, dtype=float))
        if K.shape[0] != 1:      # a time-varying (finite-horizon) schedule: judged by its own check
            return None
        dm, dp = ctl.model, arm_design_model(plant_rig)
        Cp = dm.Y @ raw_measurement_map(plant_rig)          # what the estimator is fed from the true plant
        return mismatched_closed_loop_eigs(dp.A, dp.B, Cp, dm.A, dm.B, dm.C, K, np.asarray(ctl.design.M))
    return None


def robustness(ctl: Controller, inertias: Iterable[float]) -> list[dict[str, Any]]:
    """Per hub inertia J (kg m²): the largest closed-loop |λ|, J_eff, and the rate-gain bound 2·J_eff/h."""
    out = []
    if not isinstance(ctl.rig, FlexArmRig):
        return out
    for J in sorted({float(j) for j in inertias}):
        rig = with_hub_inertia(ctl.rig, J)
        eigs = closed_loop_on(ctl, rig)
        if eigs is None:
            continue
        J_eff = effective_inertia(rig)
        h = rig.sampling.period
        out.append({"hub_inertia": J, "max_eigenvalue_magnitude": float(np.max(np.abs(eigs))),
                    "effective_inertia": J_eff, "rate_gain_bound": 2.0 * J_eff / h})
    return out


def rate_gain(ctl: Controller) -> float | None:
    """The gain (N m s/rad) of a law that feeds the tachometer straight to the torque (PD, PID, open loop).

    None for an observer-based law: its rate feedback passes through the
    estimator, which shapes it at high frequency, so the bare-body bound does
    not apply (its closed loop on the design model is checked instead).
    """
    kd = getattr(ctl, "kd", None)
    return None if kd is None else float(kd)


def check_robust(ctl: Controller, inertias: Iterable[float], field: str = "gains", force: bool = False,
                 where: str = "the rig's versions") -> list[dict[str, Any]]:
    """Refuse (GainError on ``field``) gains unstable for any hub inertia in ``inertias``, unless ``force``.

    Two tests per hub: the closed loop on the design model with that hub, and
    the rate gain against 2·J_eff/h on the converged beam (which the design
    model's few modes cannot see). Returns :func:`robustness`'s rows, each
    with ``stable`` (both tests passed).
    """
    rows = robustness(ctl, inertias)
    kd = rate_gain(ctl)
    for r in rows:
        r["stable"] = bool(r["max_eigenvalue_magnitude"] < 1.0 and (kd is None or kd < r["rate_gain_bound"]))
    bad = [r for r in rows if not r["stable"]]
    if bad and not force:
        r = bad[0]
        parts = []
        if not r["max_eigenvalue_magnitude"] < 1.0:
            parts.append(f"the closed loop on the design model is unstable (largest closed-loop eigenvalue magnitude "
                         f"{r['max_eigenvalue_magnitude']:.6g}, must be < 1)")
        if kd is not None and kd >= r["rate_gain_bound"]:
            parts.append(f"the rate gain {kd:.4g} N m s/rad is not below 2·J_eff/h = {r['rate_gain_bound']:.4g} "
                         f"(J_eff = {r['effective_inertia']:.4g} kg m², the inertia a torque meets within one "
                         f"sample of {ctl.rig.sampling.period:g} s; above it each sample's correction overshoots "
                         "and the hub rate rings at the Nyquist frequency): lower the rate gain or the bandwidth")
        raise GainError(field, None, f"with hub.inertia = {r['hub_inertia']:.4g} kg m² (one of {where}) "
                                     + "; and ".join(parts) + "; set force=true to apply anyway")
    return rows
