"""The one simulation entry point: rig + input + duration + effects → measurement.

Used by ``armlab simulate``, the controllers' offline tests, the analysis
(through the same kernels) and, step by step, the simulated driver
(:class:`Stepper`). Fixed step at the rig's rate, zero-order hold on the
command, exact for the linear part (``plant.flexarm.kernel``).

Timing convention (as a real loop: read → compute → write): row k of the
record holds the measurement taken at t_k and the command applied from t_k
to t_{k+1}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from plant.effects import Effect, apply_effects, parse_effect
from plant.effects.base import ArmTruth, ScaraTruth
from plant.effects.sensor_delay import delay_buffer, delay_rows, delay_step
from plant.errors import InputError
from plant.flexarm import kernel as arm_kernel
from plant.flexarm.strain import q_from_strain, strain_inverse
from plant.flexarm.model import arm_model
from plant.measurement import Record
from plant.rig import FlexArmRig, Rig, ScaraRig
from plant.sensors import measure_arm, measure_scara

#: controller(k, t, y_measured) -> command (float for the arm, (3,) for the SCARA)
Controller = Callable[[int, float, np.ndarray], "float | np.ndarray"]

SCARA_OUTPUTS = ("theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")


def truth_for(rig: Rig, effects: Iterable[Effect | str] | ArmTruth | ScaraTruth = ()) -> ArmTruth | ScaraTruth:
    """The truth description of rig + effects (strings in the CLI form are parsed)."""
    if isinstance(effects, (ArmTruth, ScaraTruth)):
        return effects
    effs = [parse_effect(e) if isinstance(e, str) else e for e in effects]
    return apply_effects(rig, effs)


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulation's record plus the truth behind it (for tests and the 3D ghost)."""

    record: Record
    states: np.ndarray        # (n, n_x) true state at each t_k
    outputs_true: np.ndarray  # (n, n_y) noise-free, undelayed outputs
    truth: ArmTruth | ScaraTruth


class Stepper:
    """A plant advanced one sample at a time (the simulated driver's core).

    ``measure()`` returns the measured outputs at the current time; ``apply(u)``
    holds u for one sample. Pure of clocks: the caller decides when to step.
    Noise comes from the given generator.
    """

    def __init__(self, rig: Rig, effects: Iterable[Effect | str] | ArmTruth | ScaraTruth = (),
                 rng: np.random.Generator | None = None, noise: bool = True, x0: np.ndarray | None = None):
        self.rig = rig
        self.truth = truth_for(rig, effects)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.noise = noise
        self.k = 0
        h = rig.sampling.period
        if isinstance(rig, FlexArmRig):
            self.plant = arm_kernel.build_arm_plant(rig, self.truth)
            self.x = self.plant.initial_state() if x0 is None else np.array(x0, dtype=float)
            self._wk = self.plant.workspace()
            ny = self.plant.n_outputs
            s = rig.sensors
            self._sens = (s.encoder_step, s.tach_noise, s.strain_noise) if noise else (0.0, 0.0, 0.0)
        else:
            from plant.scara import kernel as sk
            self._sk = sk
            self.params = sk.pack_params(rig, payload=self.truth.payload, viscous=self.truth.viscous,
                                         coulomb=self.truth.coulomb)
            self.nsub = sk.default_substeps(rig, h)
            self.x = _scara_x0(rig) if x0 is None else np.array(x0, dtype=float)
            self._xn = np.empty_like(self.x)
            ny = 6
            s = rig.sensors
            self._sens = ((2 * np.pi / s.encoder_counts, s.d3_resolution, s.velocity_noise) if noise
                          else (0.0, 0.0, 0.0))
        self._y = np.zeros(ny)
        self._yd = np.zeros((1, ny))
        self._ym = np.zeros((1, ny))
        self._z = np.zeros((1, ny))
        self._buf = delay_buffer(self.truth.sensor_delay, h, ny)
        self._dsamp = self.truth.sensor_delay / h

    @property
    def t(self) -> float:
        return self.k * self.rig.sampling.period

    def true_outputs(self) -> np.ndarray:
        """Noise-free, undelayed outputs at the current time (copy)."""
        self._true(self._y)
        return self._y.copy()

    def _true(self, y: np.ndarray) -> None:
        if isinstance(self.rig, FlexArmRig):
            arm_kernel.outputs(self.x, self.plant.params, y)
        else:
            y[:] = self.x[:6]

    def measure(self) -> np.ndarray:
        """Measured outputs at t_k (a view reused next call: copy to keep)."""
        self._true(self._y)
        delay_step(self._buf, self.k, self._y, self._dsamp, self._yd[0])
        if self.noise:
            self._z[0] = self.rng.standard_normal(self._y.shape[0])
        if isinstance(self.rig, FlexArmRig):
            measure_arm(self._yd, self._z, *self._sens, self._ym)
        else:
            measure_scara(self._yd, self._z, *self._sens, self._ym)
        return self._ym[0]

    def apply(self, u) -> None:
        """Hold command u for one sample and advance."""
        if isinstance(self.rig, FlexArmRig):
            arm_kernel.advance(self.x, float(u), self.plant.params, self._wk)
        else:
            self._sk.step(self.params, self.x, np.asarray(u, dtype=float), self.rig.sampling.period,
                          self.nsub, self._xn)
            self.x[:] = self._xn
        self.k += 1


def _scara_x0(rig: ScaraRig) -> np.ndarray:
    return np.array([0.0, 0.0, 0.5 * rig.link3.stroke, 0.0, 0.0, 0.0])


def simulate_full(rig: Rig, inputs: np.ndarray | Controller | None, duration: float,
                  effects: Iterable[Effect | str] | ArmTruth | ScaraTruth = (), *, noise: bool = True,
                  seed: int = 0, x0: np.ndarray | None = None, t0: float = 0.0,
                  include_q: bool = True, meta: dict | None = None) -> Simulation:
    """Simulate and keep the truth (see :func:`simulate`)."""
    truth = truth_for(rig, effects)
    n = int(round(duration * rig.sampling.rate))
    if n < 1:
        raise InputError(f"duration = {duration!r} s: shorter than one sample at {rig.sampling.rate:g} Hz")
    h = rig.sampling.period
    t = t0 + np.arange(n) * h
    controller = inputs if callable(inputs) else None
    n_in = len(rig.input_channels)
    if controller is None:
        U = np.zeros((n, n_in)) if inputs is None else np.asarray(inputs, dtype=float).reshape(n, -1) \
            if np.size(inputs) == n * n_in else None
        if U is None:
            raise InputError(f"inputs: expected {n} samples of {n_in} command(s) for {duration} s, "
                             f"got shape {np.shape(inputs)}")
        if not np.all(np.isfinite(U)):
            raise InputError("inputs: commands must be finite numbers")
    rng = np.random.default_rng(seed)
    stepper = Stepper(rig, truth, rng=rng, noise=noise, x0=x0)
    if x0 is None and isinstance(rig, FlexArmRig) and stepper.plant.clock >= 0:
        stepper.x[stepper.plant.clock] = t0   # a user term's t is the record's time
    ny = stepper._y.shape[0]
    if controller is None and isinstance(rig, FlexArmRig):
        # whole run in one compiled call; noise and delay vectorised after
        p = stepper.plant
        Ytrue = np.zeros((n, ny))
        X = np.zeros((n, p.n_aug))
        arm_kernel.run_open_loop(stepper.x, U[:, 0], p.params, stepper._wk, Ytrue, X)
        Yd = np.empty_like(Ytrue)
        delay_rows(Ytrue, stepper._dsamp, Yd)
        Z = rng.standard_normal((n, ny)) if noise else np.zeros((n, ny))
        Ym = np.empty_like(Yd)
        measure_arm(Yd, Z, *stepper._sens, Ym)
    elif controller is None:
        sk = stepper._sk
        X = sk.simulate(stepper.params, stepper.x.copy(), U, h, stepper.nsub)[:n]
        Ytrue = np.ascontiguousarray(X[:, :6])
        Yd = np.empty_like(Ytrue)
        delay_rows(Ytrue, stepper._dsamp, Yd)
        Z = rng.standard_normal((n, ny)) if noise else np.zeros((n, ny))
        Ym = np.empty_like(Yd)
        measure_scara(Yd, Z, *stepper._sens, Ym)
    else:
        Ytrue = np.zeros((n, ny))
        Ym = np.zeros((n, ny))
        X = np.zeros((n, stepper.x.shape[0]))
        Ucmd = np.zeros((n, n_in))
        for k in range(n):
            X[k] = stepper.x
            stepper._true(Ytrue[k])
            ym = stepper.measure()
            Ym[k] = ym
            u = controller(k, t[k], ym.copy()) if controller is not None else U[k]
            Ucmd[k] = u
            stepper.apply(u if n_in > 1 else float(np.asarray(u).reshape(-1)[0]))
        U = Ucmd
    cols: dict[str, np.ndarray] = {}
    if isinstance(rig, FlexArmRig):
        cols["torque"] = U[:, 0].copy()
        cols["theta"], cols["theta_dot"] = Ym[:, 0].copy(), Ym[:, 1].copy()
        for k in range(ny - 2):
            cols[f"eps{k + 1}"] = Ym[:, 2 + k].copy()
        if include_q:
            nominal = arm_model(rig)
            if nominal.C_eps.shape[0] >= nominal.n_modes:
                q = q_from_strain(Ym[:, 2:], strain_inverse(nominal.C_eps))
                for i in range(q.shape[1]):
                    cols[f"q{i + 1}"] = q[:, i].copy()
    else:
        for j, name in enumerate(rig.input_channels):
            cols[name] = U[:, j].copy()
        for j, name in enumerate(SCARA_OUTPUTS):
            cols[name] = Ym[:, j].copy()
    md = {"rig": rig.name, "kind": rig.kind, "source": "armlab simulate", "seed": str(seed),
          "noise": "spec sensors" if noise else "none"}
    md.update(meta or {})
    return Simulation(Record(t, cols, md), X, Ytrue, truth)


def simulate(rig: Rig, inputs: np.ndarray | Controller | None, duration: float,
             effects: Sequence[Effect | str] | ArmTruth | ScaraTruth = (), *, noise: bool = True,
             seed: int = 0, x0: np.ndarray | None = None, t0: float = 0.0,
             include_q: bool = True, meta: dict | None = None) -> Record:
    """Simulate a rig and return a measurement in the spec's columns.

    Parameters
    ----------
    rig : the rig (flexible arm or SCARA)
    inputs : commands on the sample grid, (n,) torque (N m) for the arm or
        (n, 3) [τ₁, τ₂, f₃] for the SCARA; or a controller
        ``f(k, t, y_measured) -> command`` called every sample; or None (zero)
    duration : s; n = round(duration × sampling.rate) samples
    effects : effects the rig file does not mention (``Effect`` or
        ``"id:param=value"``), or a ready truth description
    noise : apply the spec's sensor models (quantisation, white noise)
    seed : seed of the noise generator
    x0 : initial (augmented) state; default at rest at θ = 0
    include_q : add q1..qN estimated from the measured strains (arm)

    Returns
    -------
    Record with ``t`` and the spec's columns; ``meta`` names rig, seed and noise.
    """
    return simulate_full(rig, inputs, duration, effects, noise=noise, seed=seed, x0=x0, t0=t0,
                         include_q=include_q, meta=meta).record
