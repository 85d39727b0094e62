"""Every measured channel lags the truth by a pure delay d (s).

A ring buffer of the true outputs, read at a fractional delay by linear
interpolation between the two bracketing samples; before the buffer has d
seconds of history it returns the oldest sample (the record starts at rest).
Used by both kernels, the offline simulator and the simulated driver.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numba import njit

from plant.effects.base import EffectDef, ParamDef


def delay_buffer(delay: float, period: float, n_channels: int) -> np.ndarray:
    """Ring storage for a delay of ``delay`` s at sample time ``period`` s: (n + 2, n_channels)."""
    return np.zeros((int(np.ceil(delay / period)) + 2, n_channels))


@njit(cache=True, _nrt=False)
def delay_step(buf: np.ndarray, k: int, y: np.ndarray, delay_samples: float, out: np.ndarray) -> None:
    """Push y as sample k (0, 1, 2 …) and write y(k − delay_samples) into ``out``."""
    n, c = buf.shape
    r = k % n
    for j in range(c):
        buf[r, j] = y[j]
    if delay_samples <= 0.0:
        for j in range(c):
            out[j] = y[j]
        return
    back = min(delay_samples, float(k))
    i0 = int(np.floor(back))
    frac = back - i0
    ra = (k - i0) % n
    rb = (k - i0 - 1) % n
    for j in range(c):
        out[j] = (1.0 - frac) * buf[ra, j] + frac * buf[rb, j] if frac > 0.0 else buf[ra, j]


EFFECT = EffectDef(
    id="sensor_delay",
    kinds=("flexible_arm", "scara"),
    params=(ParamDef("delay", "s", lambda rig: (0.0, 0.1)),),
    apply=lambda truth, p, rig: replace(truth, sensor_delay=p["delay"]),
    physics="every measured channel lags the truth by a pure delay",
)


@njit(cache=True)
def delay_rows(Y: np.ndarray, delay_samples: float, out: np.ndarray) -> None:
    """Delay every row-sampled channel of Y (n, c) by ``delay_samples``, into ``out``."""
    buf = np.zeros((int(np.ceil(delay_samples)) + 2, Y.shape[1]))
    for k in range(Y.shape[0]):
        delay_step(buf, k, Y[k], delay_samples, out[k])
