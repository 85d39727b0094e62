"""DC servo motor behind a voltage amplifier, read by a tachometer: command → V → i → τ → ω.

The chain seed 002 §2 identifies ("three poles: one of the amplifier, two of
the motor", plus the armature–tachometer resonance), with the datasheet
parameters of a rig's ``[motor]`` (physics-notes §8, SI):

    amplifier      T_a V̇ = k_a u − V                      (one real pole −1/T_a)
    armature       L di/dt = V − R i − K_E ω              (physics-notes §8)
    shaft          J ω̇ = K_T i − b ω − T_f sgn ω          (J: rotor + load)
    tachometer     ω̈_t + 2ζ_t Ω_t ω̇_t + Ω_t² ω_t = Ω_t² ω  (compliant tach coupling)

State x = [V, i, θ, ω, ω_t, ω̇_t] (6,), input u (the amplifier command),
outputs y = [θ, ω_t, i, τ_m] with τ_m = K_T i. With T_a = 0 the amplifier is
ideal (V = k_a u) and the state keeps V as a fast first-order lag of 1 µs so
the layout stays fixed; with Ω_t = 0 the tachometer reads ω directly.

The default amplifier gain k_a = R/K_T (V per N m) makes u a *stall-torque*
command: a held u on a locked rotor gives τ_m = u, so u is in N m like the
``torque`` column of a measurement file.

Voltage → speed has the two motor poles, the roots of
(Ls + R)(Js + b) + K_T K_E = 0 (for the 0643-33-004 with its rotor alone
−763 and −123 s⁻¹, physics-notes §8). The Coulomb term is not in the linear
part: :func:`simulate_motor` applies it per sample as a stick–slip impulse
(``plant.effects.hub_coulomb_friction.friction_impulse``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from plant.effects.hub_coulomb_friction import friction_impulse
from plant.errors import InputError
from plant.rig import FlexArmRig

#: datasheet viscous damping, N m s/rad (seed 001 appendix A, physics-notes §8)
VISCOUS = {"0642-31-011": 1.07893e-4, "0643-33-004": 1.72628e-4, "0644-36-012": 1.72628e-4}
_IDEAL_LAG = 1e-6  # s: the "ideal" amplifier's lag, far above any sampled band


@dataclass(frozen=True)
class MotorParams:
    """Motor, amplifier and tachometer parameters, SI.

    Attributes
    ----------
    torque_constant : K_T, N m/A
    back_emf_constant : K_E, V s/rad
    resistance : R, Ω (winding + terminal)
    inductance : L, H
    inertia : J, kg m² on the shaft (rotor + load)
    viscous : b, N m s/rad
    coulomb : T_f, N m
    amplifier_gain : k_a, V per command unit (R/K_T: command in N m of stall torque)
    amplifier_time_constant : T_a, s (0: ideal amplifier)
    tach_resonance : Ω_t, rad/s, armature–tachometer resonance (0: rigid coupling)
    tach_damping : ζ_t of that resonance
    """

    torque_constant: float
    back_emf_constant: float
    resistance: float
    inductance: float
    inertia: float
    viscous: float = 0.0
    coulomb: float = 0.0
    amplifier_gain: float | None = None
    amplifier_time_constant: float = 0.0
    tach_resonance: float = 0.0
    tach_damping: float = 0.1

    def __post_init__(self) -> None:
        for name in ("torque_constant", "back_emf_constant", "resistance", "inductance", "inertia"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"motor {name} = {v!r}: must be a finite number > 0")
        for name in ("viscous", "coulomb", "amplifier_time_constant", "tach_resonance", "tach_damping"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise InputError(f"motor {name} = {v!r}: must be a finite number >= 0")

    @property
    def k_a(self) -> float:
        """Amplifier gain, V per command unit."""
        return self.resistance / self.torque_constant if self.amplifier_gain is None else self.amplifier_gain


def motor_params(rig: FlexArmRig, load_inertia: float = 0.0, **kw) -> MotorParams:
    """Parameters from a rig's ``[motor]``: J = rotor inertia + ``load_inertia``.

    The rotor inertia is ``motor.rotor_inertia`` or the datasheet value of the
    model (``Motor.rotor_inertia_or_default``); b defaults to the datasheet
    viscous damping of a known model, else 0. Other keywords set the remaining
    :class:`MotorParams` fields (amplifier, tachometer, friction).
    """
    m = rig.motor
    J = m.rotor_inertia_or_default(rig.hub.inertia) + load_inertia
    kw.setdefault("viscous", VISCOUS.get(m.model or "", 0.0))
    return MotorParams(m.torque_constant, m.back_emf_constant, m.resistance, m.inductance, J, **kw)


def state_space(p: MotorParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A (6, 6), B (6, 1), C (4, 6), D (4, 1)); x = [V, i, θ, ω, ω_t, ω̇_t], y = [θ, ω_t, i, τ_m]."""
    Ta = p.amplifier_time_constant if p.amplifier_time_constant > 0 else _IDEAL_LAG
    A = np.zeros((6, 6))
    B = np.zeros((6, 1))
    A[0, 0], B[0, 0] = -1.0 / Ta, p.k_a / Ta
    A[1, 0], A[1, 1], A[1, 3] = 1.0 / p.inductance, -p.resistance / p.inductance, -p.back_emf_constant / p.inductance
    A[2, 3] = 1.0
    A[3, 1], A[3, 3] = p.torque_constant / p.inertia, -p.viscous / p.inertia
    C = np.zeros((4, 6))
    C[0, 2] = 1.0
    C[2, 1] = 1.0
    C[3, 1] = p.torque_constant
    if p.tach_resonance > 0:
        w, z = p.tach_resonance, p.tach_damping
        A[4, 5] = 1.0
        A[5, 3], A[5, 4], A[5, 5] = w * w, -w * w, -2.0 * z * w
        C[1, 4] = 1.0
    else:
        # rigid coupling: ω_t follows ω exactly; keep the two states, decoupled and decaying
        A[4, 4] = A[5, 5] = -1.0
        C[1, 3] = 1.0
    return A, B, C, np.zeros((4, 1))


def motor_poles(p: MotorParams) -> dict[str, np.ndarray | float]:
    """Poles of command → tachometer speed, s⁻¹: ``amplifier`` (−1/T_a or nan),
    ``motor`` (the two roots of (Ls + R)(Js + b) + K_T K_E, largest magnitude
    first) and ``tach`` (the resonance pair, or empty)."""
    motor = np.roots([p.inductance * p.inertia, p.inductance * p.viscous + p.resistance * p.inertia,
                      p.resistance * p.viscous + p.torque_constant * p.back_emf_constant])
    motor = motor[np.argsort(-np.abs(motor))]
    amp = -1.0 / p.amplifier_time_constant if p.amplifier_time_constant > 0 else float("nan")
    tach = (np.roots([1.0, 2 * p.tach_damping * p.tach_resonance, p.tach_resonance**2])
            if p.tach_resonance > 0 else np.zeros(0, complex))
    return {"amplifier": amp, "motor": motor, "tach": tach[np.argsort(tach.imag)]}


def dc_gain(p: MotorParams) -> float:
    """Steady speed per held command, rad/s per unit: k_a K_T/(R b + K_T K_E)."""
    return p.k_a * p.torque_constant / (p.resistance * p.viscous + p.torque_constant * p.back_emf_constant)


def discretize(p: MotorParams, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold (A_d, B_d) of the linear part for sample time h (s), exact."""
    A, B, _, _ = state_space(p)
    aug = np.zeros((7, 7))
    aug[:6, :6], aug[:6, 6:] = A, B
    E = expm(aug * h)
    return E[:6, :6], E[:6, 6:]


def simulate_motor(p: MotorParams, u: np.ndarray, h: float, rng: np.random.Generator | None = None,
                   tach_noise: float = 0.0, encoder_step: float = 0.0,
                   x0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Simulate n samples with the command held over each (ZOH), from rest.

    Row k holds the outputs measured at t_k and the command applied from t_k
    to t_{k+1} (``plant.simulate``'s convention).

    Parameters
    ----------
    p : motor parameters
    u : (n,) commands (amplifier command units; N m with the default gain)
    h : sample time, s
    rng : noise generator (required when ``tach_noise`` > 0)
    tach_noise : std of white noise on the tachometer reading, rad/s
    encoder_step : θ quantum, rad (0: none)

    Returns
    -------
    dict of (n,) arrays: ``theta`` (measured), ``theta_dot`` (tachometer,
    measured), ``speed`` (true ω), ``current`` (A), ``torque_motor`` (N m).
    """
    u = np.asarray(u, dtype=float).ravel()
    if not np.all(np.isfinite(u)):
        raise InputError("u: commands must be finite numbers")
    if not np.isfinite(h) or h <= 0:
        raise InputError(f"h = {h!r}: sample time must be a finite number of seconds > 0")
    Ad, Bd = discretize(p, h)
    _, _, C, _ = state_space(p)
    n = u.size
    X = np.zeros((n, 6))
    x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
    for k in range(n):
        X[k] = x
        x = Ad @ x + Bd[:, 0] * u[k]
        if p.coulomb > 0.0:
            # Moreau stick–slip impulse on the shaft (the tach states follow through the coupling)
            x[3] += friction_impulse(x[3], 1.0 / p.inertia, p.coulomb, h) / p.inertia
    Y = X @ C.T
    theta, tach = Y[:, 0].copy(), Y[:, 1].copy()
    if tach_noise > 0:
        if rng is None:
            raise InputError("rng: a numpy Generator is needed for tachometer noise")
        tach = tach + tach_noise * rng.standard_normal(n)
    if encoder_step > 0:
        theta = np.floor(theta / encoder_step + 0.5) * encoder_step
    return {"theta": theta, "theta_dot": tach, "speed": X[:, 3].copy(), "current": X[:, 1].copy(),
            "torque_motor": p.torque_constant * X[:, 1]}
