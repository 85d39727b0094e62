"""What the analysis needs from a record: checks, channels, noise levels.

The analysis contract (spec §3) takes a rig and a measurement file. Before
any fitting the pair must make sense: right kind, every required channel,
uniform time at the rig's rate, long and lively enough to say anything.
Noise levels are estimated from the data itself (other rigs have other
sensors), with the rig's ``[sensors]`` as a floor for quantised channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant.errors import InputError
from plant.measurement import Record, check_against_rig
from plant.rig import FlexArmRig, Rig

MIN_SECONDS = 2.0  # shortest record worth analysing
ARM_OUTPUTS = ("theta", "theta_dot")
SCARA_OUTPUTS = ("theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")


class AnalysisInputError(InputError):
    """The rig/record pair cannot be analysed; the message says why."""


@dataclass(frozen=True, eq=False)
class Data:
    """A checked record as arrays.

    Attributes
    ----------
    t : (n,) s
    U : (n, n_u) commanded inputs
    Y : (n, n_y) measured outputs, in ``outputs`` order
    outputs : output channel names
    inputs : input channel names
    sigma : (n_y,) noise standard deviation per output (estimated)
    scale : (n_y,) error scale used to normalise residuals, ≥ sigma
    h : sample time, s
    """

    t: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    sigma: np.ndarray
    scale: np.ndarray
    h: float

    @property
    def n(self) -> int:
        return len(self.t)


def noise_std(y: np.ndarray) -> float:
    """White-noise std of a smooth signal plus noise, from its 4th difference (robust).

    Δ⁴ of white noise has variance 70σ²; a 25 Hz vibration sampled at 1 kHz
    keeps only (2π·25/1000)⁴ ≈ 6e-4 of its amplitude, so the signal hardly
    leaks in. The median absolute deviation ignores rare steps.
    """
    d4 = np.diff(y, 4)
    if d4.size == 0:
        return 0.0
    mad = np.median(np.abs(d4 - np.median(d4)))
    return float(1.4826 * mad / np.sqrt(70.0))


def error_scale(sigma: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """The analysis's error scale s_c of each channel (n_y,): its noise σ_c, or 0.1 % of its spread (the
    channel's standard deviation) where the noise is smaller — errors below that are irrelevant whatever
    the noise. The verdict and the live monitor judge on this one scale."""
    return np.maximum(np.asarray(sigma, float), 1e-3 * np.maximum(np.asarray(spread, float), 1e-12))


def _resolution(y: np.ndarray) -> float:
    """The quantum of a quantised channel (smallest nonzero step), or 0."""
    d = np.abs(np.diff(y))
    d = d[d > 0]
    if d.size < 10:
        return 0.0
    q = float(np.min(d))
    # quantised if (almost) every step is a multiple of the smallest one
    ratio = d / q
    return q if np.mean(np.abs(ratio - np.round(ratio)) < 1e-3) > 0.95 else 0.0


def prepare(rig: Rig, rec: Record) -> Data:
    """Check a record against a rig and return arrays for the analysis.

    Raises
    ------
    AnalysisInputError
        Wrong kind, missing channel, wrong rate, too short or too quiet.
    """
    try:
        check_against_rig(rec, rig)
    except InputError as exc:
        raise AnalysisInputError(str(exc)) from None
    if rec.duration < MIN_SECONDS:
        raise AnalysisInputError(f"record too short to analyse: {rec.duration:.3g} s, need at least {MIN_SECONDS:g} s")
    if isinstance(rig, FlexArmRig):
        outputs = ARM_OUTPUTS + tuple(f"eps{k + 1}" for k in range(len(rig.gauges.positions)))
    else:
        outputs = SCARA_OUTPUTS
    inputs = rig.input_channels
    U = rec.matrix(inputs)
    Y = rec.matrix(outputs)
    sigma = np.array([noise_std(Y[:, j]) for j in range(Y.shape[1])])
    for j, name in enumerate(outputs):
        res = _resolution(Y[:, j])
        sigma[j] = max(sigma[j], res / np.sqrt(12.0))
    if isinstance(rig, FlexArmRig):
        sigma[0] = max(sigma[0], rig.sensors.encoder_step / np.sqrt(12.0) if _resolution(Y[:, 0]) else 0.0)
    spread = Y.std(axis=0)
    lively = spread > 3.0 * np.maximum(sigma, 1e-15)
    umax = np.abs(U - U.mean(axis=0)).max(axis=0)
    if not np.any(umax > 0) or not np.any(lively):
        raise AnalysisInputError(
            "record too quiet to analyse: the inputs barely change and the outputs stay within their noise "
            f"({', '.join(f'{c} std {s:.3g}' for c, s in zip(outputs, spread))}); excite the rig (a step, pulses, a chirp)")
    scale = error_scale(sigma, spread)
    return Data(t=rec.t.copy(), U=U, Y=Y, outputs=outputs, inputs=inputs, sigma=sigma, scale=scale,
                h=rec.period)
