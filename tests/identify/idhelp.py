"""Helpers of the identification tests: experiments on the simulator and their independent truth.

The truth of a simulated free vibration is the simulated system's own modes. The simulator's modal
damping (plant.effects.modal_damping) is classical in the released arm's modes with ratio ζ, so by the
theory of classically damped systems each mode of the arm it simulates has |λ| = ωᵢ, the undamped
frequency, and −Re λ/|λ| = ζ exactly:

    hub free: ωᵢ² the eigenvalues of (K_L, M_L) (1.9), the rigid rotation left out;
    hub locked: the braked rig (a hub heavy enough to hold it), whose released modes are the
    clamped-free ones, (K, M_qq), to 1e-6.

Computed here from the model matrices, not with the code under test.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eigh

from plant.flexarm.model import arm_model
from plant.measurement import Record
from plant.rig import FlexArmRig, load_rig, with_values

RIG = load_rig("flexarm-default")
N = 20000  # 20 s at 1 kHz


def damped_truth(rig: FlexArmRig, ratio: float, hub: str) -> tuple[np.ndarray, np.ndarray]:
    """(f_n Hz, ζ) of the simulator's damped linear arm, ascending.

    Hub locked: the simulator's arm is the braked rig (``braked``), whose hub
    inertia puts its modes on the clamped-free ones: the clamped-free model of
    ``rig`` is that system (to 1e-6), whatever the nominal mode set.
    """
    m = arm_model(rig) if hub == "free" else arm_model(rig, boundary="clamped-free")
    lam = eigh(m.KL, m.ML, eigvals_only=True)[1:] if hub == "free" else eigh(m.K, m.Mqq, eigvals_only=True)
    return np.sqrt(lam) / (2 * math.pi), np.full(len(lam), float(ratio))


def doublet(amplitude: float = 0.5, width: float = 0.02, start: float = 0.1) -> np.ndarray:
    """A rest-to-rest bang-bang move (+a then −a for ``width`` s each): the 'release after a move'."""
    u = np.zeros(N)
    i, k = int(start * 1000), int(width * 1000)
    u[i:i + k], u[i + k:i + 2 * k] = amplitude, -amplitude
    return u


def ramp_torque(peak: float = 0.25, period: float = 5.0) -> np.ndarray:
    """Slow triangles: up and down positive, then up and down negative, twice in 20 s."""
    t = np.arange(N) / 1000.0
    ph = np.mod(t, period) / period
    tri = np.where(ph < 0.5, 2 * ph, 2 - 2 * ph)
    return peak * tri * np.where(np.mod(t, 2 * period) < period, 1.0, -1.0)


def braked(rig: FlexArmRig) -> FlexArmRig:
    """The same arm with its hub held by a brake (an inertia 10⁶ times the arm's)."""
    return with_values(rig, {"hub.inertia": 1e5})


def record_from(cols: dict[str, np.ndarray], h: float = 1e-3) -> Record:
    n = len(next(iter(cols.values())))
    return Record(np.arange(n) * h, dict(cols), {})
