"""Helpers of the identification tests: experiments on the simulator and their independent truth.

The truth of a simulated free vibration is the simulated system's own modes:
the eigenvalues λ of the damped linear model the simulator integrates,

    M ẍ + D ẋ + K x = 0,   hub free: M = M_L, K = K_L (1.9), D = diag(0, D_q);
                           hub locked: M = M_qq, K = K, D = D_q,

with D_q = M_qq V diag(2ζωᵢ) Vᵀ M_qq the simulator's modal damping on the
hub-locked modes (plant.effects.modal_damping). Frequencies |λ|/2π, damping
−Re λ/|λ|. Computed here from the model matrices, not with the code under test.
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
    lam, V = eigh(m.K, m.Mqq)
    MV = m.Mqq @ V
    Dq = MV @ np.diag(2 * ratio * np.sqrt(lam)) @ MV.T
    n = m.n_modes
    if hub == "free":
        M, K = m.ML, m.KL
        D = np.zeros((n + 1, n + 1))
        D[1:, 1:] = Dq
    else:
        M, K, D = m.Mqq, m.K, Dq
    k = M.shape[0]
    A = np.block([[np.zeros((k, k)), np.eye(k)], [-np.linalg.solve(M, K), -np.linalg.solve(M, D)]])
    ev = np.linalg.eigvals(A)
    ev = ev[ev.imag > 1e-6]
    ev = ev[np.argsort(np.abs(ev))]
    return np.abs(ev) / (2 * math.pi), -ev.real / np.abs(ev)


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
