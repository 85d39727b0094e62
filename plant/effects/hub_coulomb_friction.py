"""Coulomb friction with stiction at the hub: −T_c·sign(θ̇), sticking near θ̇ = 0.

Acts on the motor side of the drive (the rotor when the drive is compliant).
Simulated by time-stepping (Moreau): after each smooth sub-step the friction
impulse that would stop the joint is computed; if it is within T_c·h the
joint sticks, else an impulse −sign(v)·T_c·h is applied. This gives true
stick-slip (the velocity is exactly zero while the applied torque is below
T_c) with no stiff regularisation, stable at any step.
"""

from __future__ import annotations

from dataclasses import replace

from numba import njit

from plant.effects.base import EffectDef, ParamDef


@njit(cache=True, _nrt=False)
def friction_impulse(v: float, w: float, torque: float, h: float) -> float:
    """Impulse (N m s) on a joint of velocity v (rad/s) and inverse inertia w (1/(kg m²)).

    Returns the impulse that stops the joint if its magnitude is at most
    T_c·h (stick), else −sign(v)·T_c·h (slip).
    """
    if torque <= 0.0:
        return 0.0
    p_stop = -v / w
    p_max = torque * h
    if abs(p_stop) <= p_max:
        return p_stop
    return -p_max if v > 0.0 else p_max


EFFECT = EffectDef(
    id="hub_coulomb_friction",
    kinds=("flexible_arm",),
    params=(ParamDef("torque", "N m", lambda rig: (0.0, 0.5 * rig.motor.peak_torque),
                     doc="Coulomb (= break-away) friction torque"),),
    apply=lambda truth, p, rig: replace(truth, coulomb=p["torque"]),
    physics="−T_c·sign(θ̇) at the hub, with stiction near θ̇ = 0",
)
