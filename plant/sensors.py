"""Sensor models of the spec (§1 `[sensors]`, §2): quantisation and white noise.

One compiled function serves the offline simulator (all samples at once) and
the simulated driver (one row per loop cycle): the noise draws ``Z`` are
standard normal numbers supplied by the caller from an explicit
``numpy.random.Generator``, so runs are reproducible.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, _nrt=False)
def quantize(v: float, step: float) -> float:
    """v rounded to the nearest multiple of ``step`` (no rounding if step = 0)."""
    if step <= 0.0:
        return v
    return np.floor(v / step + 0.5) * step


@njit(cache=True, _nrt=False)
def measure_arm(Y, Z, enc_step, tach_sigma, strain_sigma, out):
    """Measured arm outputs from true ones, rows of Y = [θ, θ̇, ε₁..ε_k].

    θ is quantised to the encoder step (rad); θ̇ gets white noise of std
    ``tach_sigma`` (rad/s); each strain gets ``strain_sigma``. Y, Z, out: (n, 2 + k).
    """
    for r in range(Y.shape[0]):
        out[r, 0] = quantize(Y[r, 0], enc_step)
        out[r, 1] = Y[r, 1] + tach_sigma * Z[r, 1]
        for c in range(2, Y.shape[1]):
            out[r, c] = Y[r, c] + strain_sigma * Z[r, c]


@njit(cache=True, _nrt=False)
def measure_scara(Y, Z, enc_step, d3_step, vel_sigma, out):
    """Measured SCARA outputs, rows of Y = [θ₁, θ₂, d₃, θ̇₁, θ̇₂, ḋ₃].

    Joint angles quantised to ``enc_step`` (rad), d₃ to ``d3_step`` (m),
    velocities with white noise ``vel_sigma``.
    """
    for r in range(Y.shape[0]):
        out[r, 0] = quantize(Y[r, 0], enc_step)
        out[r, 1] = quantize(Y[r, 1], enc_step)
        out[r, 2] = quantize(Y[r, 2], d3_step)
        for c in range(3, 6):
            out[r, c] = Y[r, c] + vel_sigma * Z[r, c]
