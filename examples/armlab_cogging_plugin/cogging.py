"""An example effect plugin: motor cogging torque (entry-point group ``armlab.effects``).

Same interface as the built-in effects (``plant/effects/<id>.py``): a module
with ``EFFECT``, an :class:`~plant.effects.base.EffectDef`. Its physics is a
user term of the plant kernel (``plant.effects.user``), so the simulation, the
simulated driver and the analysis all run it. Install the package (``pip
install examples/armlab_cogging_plugin``) and ``armlab simulate --effect
cogging:amplitude=0.004,periods=24`` and ``armlab analyze`` know it.
"""

from __future__ import annotations

from dataclasses import replace

from plant.effects.base import EffectDef, ParamDef, constant
from plant.effects.user import compile_term, parse_expression

_TREE = parse_expression("-a * sin(n * theta)", ("a", "n"))


def _apply(truth, p, rig):
    term = compile_term(_TREE, {"a": p["amplitude"], "n": p["periods"]}, "hub_torque", rig, "cogging")
    return replace(truth, user_terms=tuple(truth.user_terms) + (term,))


EFFECT = EffectDef(
    id="cogging",
    kinds=("flexible_arm",),
    params=(ParamDef("amplitude", "N m", constant(0.0, 0.5), doc="cogging torque amplitude"),
            ParamDef("periods", "1/rev", constant(1.0, 200.0), doc="periods per revolution (LCM of poles, slots)")),
    apply=_apply,
    physics="cogging torque −a·sin(n θ) of the motor's poles and slots",
)
