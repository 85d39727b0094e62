"""A dead band of width b between the motor rotor and the hub.

Inside the band no torque is transmitted; in contact the gear mesh acts as a
stiff spring k_c with a little damping. If a hub compliance is also present
its stiffness is the mesh's; otherwise k_c puts the rotor-on-mesh frequency
at ``CONTACT_HZ``. θ is measured on the motor side.
"""

from __future__ import annotations

from dataclasses import replace

from numba import njit

from plant.effects.base import EffectDef, ParamDef

CONTACT_HZ = 150.0    # rotor against the mesh, Hz, when no compliance is given
CONTACT_DAMPING = 0.1  # damping ratio of the mesh contact


@njit(cache=True, _nrt=False)
def deadzone_torque(delta: float, delta_dot: float, half_width: float, k: float, c: float) -> float:
    """Torque (N m) the rotor transmits to the hub for a twist δ = θ_m − θ_h (rad)."""
    if delta > half_width:
        return k * (delta - half_width) + c * delta_dot
    if delta < -half_width:
        return k * (delta + half_width) + c * delta_dot
    return 0.0


EFFECT = EffectDef(
    id="backlash",
    kinds=("flexible_arm",),
    params=(ParamDef("width", "rad", lambda rig: (0.0, 0.2)),),
    apply=lambda truth, p, rig: replace(truth, backlash=p["width"]),
    physics="dead band between motor and hub",
)
