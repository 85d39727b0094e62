"""LQR + estimator controllers of the flexible arm: ``lqr``, ``lqr-kalman``, ``lqr-finite``.

Per cycle (filter-form estimator, ``controllers.estimators``):

    x̂(k|k) = F x̂(k|k−1) + G y(k)                       (F = I − MC, G = MY)
    u(k)   = clip(K (x_ref − x̂(k|k)), ±peak_torque)    x_ref = [θ_ref, 0, θ̇_ref, 0]
    x̂(k+1|k) = A x̂(k|k) + B u(k)

The estimator is fed the *clipped* torque, so saturation does not corrupt
the estimate (the estimator's form of anti-windup; the LQR itself has no
integrator). setpoint is [θ_ref] (1,), or [θ_ref, θ̇_ref, θ̈_ref] (3,) when
the reference generator supplies its derivatives (θ̈_ref is not used).

``lqr-finite`` applies the finite-horizon gains K(k) of the seed's backward
recursion, k counted in samples since the setpoint last changed (or since
``reset``); beyond the horizon it applies the steady-state gain, the limit
of the recursion.

The three lines run as one compiled call (``controllers.kernels.lqg_step``)
on the estimator's buffers: ≈ 1.5 µs per step (bench/controller_step.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from controllers.armmodel import arm_design_model
from controllers.base import Controller, GainError, check_keys, jsonable, matrix, positive, stability_margin, \
    symmetric_psd
from controllers.estimators import Estimator, filter_gain, kalman_gain, observer_gain, torque_process_noise
from controllers.kernels import lqg_step
from controllers.lqr import PRESETS, closed_loop_eigs, continuous_poles, finite_horizon_gains, lqr_gain, \
    preset_weights, seed_weights

# lqr-kalman: std of the unknown torque per sample (N m), a third of the
# motor's datasheet friction (0.0565 N m), which the nominal model leaves out.
TORQUE_NOISE = 0.02
# lqr-finite: default horizon, s.
HORIZON = 2.0
# lqr observer, preset "armlab": Ro = the sensor covariance (each measurement
# weighted by its noise), Qo = OBSERVER_QO·I, a uniform per-sample state weight
# (≈ 1e-4 rad, m, rad/s, m/s). Preset "seed": the dual of the seed's control
# weights, Qo = Q_seed, Ro = 2 I (physics-notes.md §7): a fast observer that
# trusts the measurements — the pattern of the thesis's L, but it passes the
# tachometer noise straight into the torque (docs/controllers.md).
OBSERVER_QO = 1e-8
SEED_OBSERVER_RO = 2.0


@dataclass(frozen=True, eq=False)
class LqgDesign:
    """Everything about a set of gains that does not change while it runs.

    Attributes
    ----------
    K : (1, n) steady-state gain (lqr-finite: the gain beyond the horizon)
    M : (n, p) filter-form estimator gain; L = A M is the seed's predictor gain
    Ks : (H, 1, n) finite-horizon gains, or None
    weights : the weights the gains were designed from (JSON-able arrays)
    preset : name of the preset the weights came from, or None
    direct : names of the gains set directly rather than designed
    eigs : (2n,) discrete closed-loop eigenvalues on the linear model
    forced : the gains were applied despite an unstable closed loop
    """

    K: np.ndarray
    M: np.ndarray
    Ks: np.ndarray | None
    weights: dict[str, np.ndarray]
    preset: str | None
    direct: tuple[str, ...] = ()
    eigs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    forced: bool = False


class ArmLqg(Controller):
    """Steady-state LQR + DARE observer (``lqr``) or Kalman filter (``lqr-kalman``)."""

    name = "lqr"
    kind = "flexible_arm"
    estimator_kind = "observer"
    weight_keys: tuple[str, ...] = ("preset", "Q", "R", "Qo", "Ro")

    def __init__(self, rig, design: LqgDesign | None = None):
        super().__init__(rig)
        self.model = dm = arm_design_model(rig)
        self.design = design if design is not None else self._design_from({}, base=None)
        d = self.design
        self._est = Estimator(dm.A, dm.B, dm.C, dm.Y, d.M)
        self._k = np.ascontiguousarray(d.K[0])
        self._kv_index = dm.n_modes + 1
        self._umax = dm.u_max
        self._q = np.zeros(dm.n_modes)
        self._pinv = np.ascontiguousarray(dm.pinv)

    # ---- hot path
    def step(self, y: np.ndarray, setpoint: np.ndarray) -> float:
        e = self._est
        return lqg_step(e.W, self._k, self._kv_index, self._umax, y, setpoint, e.buf)

    # ---- telemetry and state
    @property
    def estimate(self) -> np.ndarray:
        return self._est.x

    @property
    def q_measured(self) -> np.ndarray:
        np.dot(self._pinv, self._est.eps_last, out=self._q)
        return self._q

    @property
    def last_y(self) -> np.ndarray:
        """The measurement of the last step (or of ``reset``)."""
        return self._est.y_last

    @property
    def u(self) -> float:
        """The torque of the last step, N m."""
        return float(self._est.buf[-1])

    @property
    def setpoint(self) -> float:
        """The θ reference of the last step, rad."""
        return float(self._est.buf[-2])

    def reset(self, y: np.ndarray) -> None:
        self._est.reset(y)

    def transfer_state(self, old: Controller) -> None:
        est = getattr(old, "_est", None)
        if isinstance(est, Estimator) and est.buf.shape == self._est.buf.shape:
            self._est.load(est)
            return
        if getattr(old, "kind", None) == self.kind and getattr(old, "last_y", None) is not None:
            self.reset(old.last_y)
            self._est.buf[-2] = getattr(old, "setpoint", 0.0)
            self._est.buf[-1] = getattr(old, "u", 0.0)

    # ---- gains
    def gains(self) -> dict[str, Any]:
        d, dm = self.design, self.model
        ctl = np.linalg.eigvals(dm.A - dm.B @ d.K)
        est = np.linalg.eigvals(dm.A - dm.A @ d.M @ dm.C)
        return {
            "controller": self.name, "estimator": self.estimator_kind,
            "K": jsonable(d.K), "L": jsonable(dm.A @ d.M), "M": jsonable(d.M),
            "state": dm.state_names, "measurement": dm.measurement_names,
            "preset": d.preset, "set_directly": list(d.direct),
            "weights": {k: jsonable(v) for k, v in d.weights.items()},
            "max_eigenvalue_magnitude": float(np.max(np.abs(d.eigs))),
            "controller_poles": jsonable(continuous_poles(ctl, dm.h)),
            "estimator_poles": jsonable(continuous_poles(est, dm.h)),
            "sample_time": dm.h, "forced": d.forced,
        }

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "ArmLqg":
        dm = self.model
        check_keys("gains", gains, self._gain_keys())
        if "L" in gains and "M" in gains:
            raise GainError("gains", sorted(gains), "give the estimator gain once: L (predictor form) or M (filter form)")
        K, M = self.design.K, self.design.M
        direct = set(self.design.direct)
        if "K" in gains:
            K = matrix("gains.K", gains["K"], (1, dm.n))
            direct.add("K")
        if "L" in gains:
            L = matrix("gains.L", gains["L"], (dm.n, dm.C.shape[0]))
            M = np.linalg.solve(dm.A, L)  # L = A M; A = e^{A_c h} is always invertible
            direct.add("L")
        if "M" in gains:
            M = matrix("gains.M", gains["M"], (dm.n, dm.C.shape[0]))
            direct.add("L")
        design = self._checked(replace(self.design, K=K, M=M, direct=tuple(sorted(direct))), force)
        return type(self)(self.rig, design)

    def with_weights(self, weights: Mapping[str, Any]) -> "ArmLqg":
        return type(self)(self.rig, self._design_from(weights, base=self.design))

    def _gain_keys(self) -> tuple[str, ...]:
        return ("K", "L", "M")

    # ---- design
    def _checked(self, d: LqgDesign, force: bool, where: str = "gains") -> LqgDesign:
        dm = self.model
        eigs = closed_loop_eigs(dm.A, dm.B, d.K, dm.C, d.M)
        rho = stability_margin(where, eigs, force)
        return replace(d, eigs=eigs, forced=rho >= 1.0)

    def _weights_from(self, weights: Mapping[str, Any], base: LqgDesign | None) -> tuple[dict, str | None]:
        """Validated weights: explicit keys, else the preset's, else the current ones."""
        dm = self.model
        check_keys("weights", weights, self.weight_keys)
        preset = weights.get("preset")
        if preset is not None and preset not in PRESETS:
            raise GainError("weights.preset", preset, f"unknown preset; expected one of {', '.join(PRESETS)}")
        if base is not None and preset is None:
            w, preset = dict(base.weights), base.preset
        else:
            w, preset = self._preset(preset or "armlab"), preset or "armlab"
        n, p = dm.n, dm.C.shape[0]
        shapes = {"Q": (n, n), "R": (1, 1), "S": (n, n), "Qo": (n, n), "Ro": (p, p), "QN": (n, n), "RN": (p, p)}
        explicit = False
        for key, shape in shapes.items():
            if key in weights:
                a = matrix(f"weights.{key}", weights[key], shape, diag_ok=True)
                w[key] = symmetric_psd(f"weights.{key}", a, definite=key in ("R", "Ro", "RN"))
                explicit = True
        if "torque_noise" in weights:
            sigma = positive("weights.torque_noise", weights["torque_noise"])
            w["torque_noise"] = np.array(sigma)
            if "QN" not in weights:
                w["QN"] = torque_process_noise(dm.B, sigma)
            explicit = True
        if "horizon" in weights:
            H = positive("weights.horizon", weights["horizon"])
            if round(H / dm.h) < 1 or H > 600.0:
                raise GainError("weights.horizon", weights["horizon"], f"must be between one sample ({dm.h} s) and 600 s")
            w["horizon"] = np.array(H)
            explicit = True
        return w, (preset if not explicit else (f"{preset}+custom" if preset else "custom"))

    def _preset(self, preset: str) -> dict[str, np.ndarray]:
        dm = self.model
        w = {k: v for k, v in preset_weights(dm, preset).items() if k in ("Q", "R")}
        if preset == "seed":
            w["Qo"] = seed_weights(dm.n_modes)["Q"]
            w["Ro"] = SEED_OBSERVER_RO * np.eye(dm.C.shape[0])
        else:
            w["Qo"] = OBSERVER_QO * np.eye(dm.n)
            w["Ro"] = np.array(dm.Rz)
        return w

    def _estimator(self, w: dict[str, np.ndarray]) -> np.ndarray:
        dm = self.model
        _, X = observer_gain(dm.A, dm.C, w["Qo"], w["Ro"])
        return filter_gain(X, dm.C, w["Ro"])

    def _design_from(self, weights: Mapping[str, Any], base: LqgDesign | None) -> LqgDesign:
        dm = self.model
        w, preset = self._weights_from(weights, base)
        K, _ = lqr_gain(dm.A, dm.B, w["Q"], w["R"])
        M = self._estimator(w)
        return self._checked(LqgDesign(K=K, M=M, Ks=None, weights=w, preset=preset), False, "weights")


class ArmLqgKalman(ArmLqg):
    """Steady-state LQR + steady-state Kalman filter (``lqr-kalman``).

    Noise model: an unknown torque of std ``torque_noise`` (N m) per sample,
    QN = σ²BBᵀ + 1e-12 I, and the sensor covariance RN of the rig's
    ``[sensors]`` (``controllers.armmodel``).
    """

    name = "lqr-kalman"
    estimator_kind = "kalman"
    weight_keys = ("preset", "Q", "R", "QN", "RN", "torque_noise")

    def _preset(self, preset: str) -> dict[str, np.ndarray]:
        dm = self.model
        w = {k: v for k, v in preset_weights(dm, preset).items() if k in ("Q", "R")}
        w["torque_noise"] = np.array(TORQUE_NOISE)
        w["QN"] = torque_process_noise(dm.B, TORQUE_NOISE)
        w["RN"] = np.array(dm.Rz)
        return w

    def _estimator(self, w: dict[str, np.ndarray]) -> np.ndarray:
        dm = self.model
        _, P = kalman_gain(dm.A, dm.C, w["QN"], w["RN"])
        return filter_gain(P, dm.C, w["RN"])


class ArmLqgFinite(ArmLqg):
    """Finite-horizon LQR (seed recursion, final weight S) + DARE observer (``lqr-finite``)."""

    name = "lqr-finite"
    weight_keys = ("preset", "Q", "R", "S", "horizon", "Qo", "Ro")

    def __init__(self, rig, design: LqgDesign | None = None):
        super().__init__(rig, design)
        self._H = self.design.Ks.shape[0]
        self.k = 0
        self._make_rows()

    def _make_rows(self) -> None:
        # row views made once: indexing a list in step allocates nothing
        Ks = self.design.Ks
        self._rows = [Ks[i, 0] for i in range(Ks.shape[0])] + [self._k]

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_rows"]  # views would pickle as copies of Ks: rebuilt on load
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_rows()

    def step(self, y: np.ndarray, setpoint: np.ndarray) -> float:
        e = self._est
        if setpoint[0] != e.buf[-2]:
            self.k = 0  # a new target starts a new horizon
        k = self._rows[self.k if self.k < self._H else self._H]
        self.k += 1
        return lqg_step(e.W, k, self._kv_index, self._umax, y, setpoint, e.buf)

    def reset(self, y: np.ndarray) -> None:
        super().reset(y)
        self.k = 0

    def transfer_state(self, old: Controller) -> None:
        super().transfer_state(old)
        self.k = int(getattr(old, "k", 0)) if isinstance(old, ArmLqgFinite) else 0

    def _gain_keys(self) -> tuple[str, ...]:
        return ("L", "M")

    def with_gains(self, gains: Mapping[str, Any], force: bool = False) -> "ArmLqgFinite":
        if isinstance(gains, Mapping) and "K" in gains:
            raise GainError("gains.K", None, "the lqr-finite gains K(k) are designed from weights "
                                             "(Q, R, S, horizon); set weights, or set the estimator gain L")
        return super().with_gains(gains, force)

    def _preset(self, preset: str) -> dict[str, np.ndarray]:
        w = super()._preset(preset)
        w["S"] = preset_weights(self.model, preset)["S"]
        w["horizon"] = np.array(HORIZON)
        return w

    def _design_from(self, weights: Mapping[str, Any], base: LqgDesign | None) -> LqgDesign:
        dm = self.model
        w, preset = self._weights_from(weights, base)
        K, _ = lqr_gain(dm.A, dm.B, w["Q"], w["R"])
        steps = int(round(float(w["horizon"]) / dm.h))
        Ks = finite_horizon_gains(dm.A, dm.B, w["Q"], w["R"], w["S"], steps)
        M = self._estimator(w)
        return self._checked(LqgDesign(K=K, M=M, Ks=Ks, weights=w, preset=preset), False, "weights")

    def gains(self) -> dict[str, Any]:
        out = super().gains()
        Ks = self.design.Ks
        out.update({"K": jsonable(Ks[0]), "K_final": jsonable(Ks[-1]), "K_steady": jsonable(self.design.K),
                    "horizon": Ks.shape[0] * self.model.h, "horizon_steps": int(Ks.shape[0])})
        return out

