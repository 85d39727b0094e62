"""Open-loop excitations a lab uses: steps, bang-bang pulses, chirps, PRBS.

Each returns the command sequence on the rig's sample grid (zero-order hold):
shape (n,) of hub torque (N m) for the arm, (n, 3) of [τ₁, τ₂, f₃] for the
SCARA, where f₃ always carries the quill's weight m₃g so the quill floats.
Closed-loop experiments (setpoint steps under a controller) live in
``controllers``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from plant.errors import InputError
from plant.measurement import read_csv
from plant.rig import FlexArmRig, Rig

NAMES = ("step", "pulses", "chirp", "prbs", "zero")


def n_samples(rig: Rig, duration: float) -> int:
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration = {duration!r}: must be a finite number of seconds > 0")
    return int(round(duration * rig.sampling.rate))


def _shape(name: str, n: int, rate: float, rng: np.random.Generator, *, start: float = 0.1,
           f0: float = 0.5, f1: float = 40.0, pulse: float = 0.3, hold: float = 0.02) -> np.ndarray:
    """Unit-amplitude waveform (n,) on a grid of ``rate`` Hz."""
    t = np.arange(n) / rate
    if name == "zero":
        return np.zeros(n)
    if name == "step":
        return (t >= start).astype(float)
    if name == "chirp":
        T = max(t[-1], 1.0 / rate)
        return np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / T * t**2))
    if name == "pulses":
        # rest-to-rest bang-bang moves, alternating direction: +1 −1 (rest) −1 +1 (rest) …
        period = 4 * pulse + 2 * 0.5
        ph = np.mod(t, 2 * period) / (2 * period)
        u = np.zeros(n)
        seg = 2 * pulse / (2 * period)
        rest = 0.5 / (2 * period)
        a = ph < seg / 2
        u[a] = 1.0
        u[(ph >= seg / 2) & (ph < seg)] = -1.0
        b0 = seg + rest
        u[(ph >= b0) & (ph < b0 + seg / 2)] = -1.0
        u[(ph >= b0 + seg / 2) & (ph < b0 + seg)] = 1.0
        return u
    if name == "prbs":
        k = max(1, int(round(hold * rate)))
        levels = rng.choice([-1.0, 1.0], size=n // k + 1)
        return np.repeat(levels, k)[:n]
    raise InputError(f"input {name!r}: must be one of {', '.join(NAMES)} or a CSV file")


def excitation(rig: Rig, name: str, duration: float, amplitude: float | None = None,
               seed: int = 0, **shape_kw) -> np.ndarray:
    """Command sequence for a named excitation (see module docstring).

    ``amplitude`` in N m for the arm (default: 1 % of the peak torque for a
    chirp — the undamped nominal arm resonates hard —, 5 % for steps and
    PRBS, 30 % for rest-to-rest pulses), in N m on joints 1–2 (default 2 % of
    the limits) for the SCARA.
    """
    n = n_samples(rig, duration)
    rng = np.random.default_rng(seed)
    w = _shape(name, n, rig.sampling.rate, rng, **shape_kw)
    if isinstance(rig, FlexArmRig):
        frac = {"pulses": 0.3, "chirp": 0.01}.get(name, 0.05)
        a = amplitude if amplitude is not None else frac * rig.motor.peak_torque
        return a * w
    a1 = amplitude if amplitude is not None else 0.02 * rig.limits.tau1
    a2 = a1 * rig.limits.tau2 / rig.limits.tau1
    w2 = _shape(name, n, rig.sampling.rate, np.random.default_rng(seed + 1), **shape_kw)
    hold = rig.link3.mass * rig.gravity
    return np.column_stack([a1 * w, -a2 * w2, np.full(n, hold)])


def input_from_csv(rig: Rig, path: str | Path, duration: float) -> np.ndarray:
    """Commands from a CSV with ``t`` and the rig's input columns, held (ZOH) onto the rig's grid."""
    rec = read_csv(path)
    cols = rig.input_channels
    missing = [c for c in cols if c not in rec]
    if missing:
        raise InputError(f"{path}: input file lacks column(s) {', '.join(missing)}")
    n = n_samples(rig, duration)
    tq = rec.t[0] + np.arange(n) / rig.sampling.rate
    idx = np.clip(np.searchsorted(rec.t, tq + 1e-9 / rig.sampling.rate, side="right") - 1, 0, rec.n - 1)
    U = np.column_stack([rec[c][idx] for c in cols])
    return U[:, 0] if U.shape[1] == 1 else U
