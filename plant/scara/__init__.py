"""SCARA "Chula 2": kinematics, Lagrange dynamics and their Newton–Euler check.

physics-notes.md §5, with the seed errata §6 S1–S12. The numba simulation
kernel lives in :mod:`plant.scara.kernel` and is not imported here, so that
importing the kinematics does not pay for numba.
"""

from __future__ import annotations

from plant.scara.dynamics import (ScaraParams, bias, coriolis_matrix, energy, forward_dynamics, gravity,
                                  inverse_dynamics, mass_matrix, scara_params)
from plant.scara.kinematics import UnreachableError, forward, frames, inverse, inverse_all, jacobian, reach
from plant.scara.newton_euler import rne

__all__ = ["ScaraParams", "UnreachableError", "bias", "coriolis_matrix", "energy", "forward", "forward_dynamics",
           "frames", "gravity", "inverse", "inverse_all", "inverse_dynamics", "jacobian", "mass_matrix", "reach",
           "rne", "scara_params"]
