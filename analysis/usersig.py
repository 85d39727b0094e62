"""Analysis signatures for effects the library does not ship: user effects (spec §3.2) and plugins.

A user effect (``plant.effects.user.UserEffect``) is fitted, screened, ranked and
laddered exactly like a library effect: it gets a :class:`Signature` whose
vector is its parameters (in file order), whose probe is the file's initial
values (a parameter starting at 0 is probed at a tenth of its bounds' larger
magnitude) and whose bounds are the file's. A plugin that brings no
``SIGNATURE`` of its own gets the same generic one from its ``ParamDef`` s
(scalar parameters only).
"""

from __future__ import annotations

import numpy as np

from analysis.signatures.base import Signature, before_after, fmt


def _probe(values, bounds) -> np.ndarray:
    out = []
    for v, (lo, hi) in zip(values, bounds):
        out.append(v if v != 0.0 else 0.1 * max(abs(lo), abs(hi)))
    return np.array(out, float)


def generic_signature(effect_id: str, kinds, names, initial, bounds, physics: str, words: str = "") -> Signature:
    names = tuple(names)
    lo = np.array([b[0] for b in bounds], float)
    hi = np.array([b[1] for b in bounds], float)
    probe = _probe(list(initial), list(bounds))

    def explain(fit, ev, ctx) -> str:
        vals = ", ".join(f"{k} = {fmt(fit['params'][k], fit['sigma'].get(k), '')}" for k in names)
        return (f"{words or physics}. Fitted {vals}. " + before_after(fit))

    return Signature(
        id=effect_id, kinds=tuple(kinds), vector=names,
        to_params=lambda v, ctx: {k: float(x) for k, x in zip(names, v)},
        probe=lambda ctx: probe.copy(),
        bounds=lambda ctx: (lo.copy(), hi.copy()),
        evidence=lambda ctx: {}, explain=explain,
        doc=physics, recipe=(effect_id, tuple(kinds), names, tuple(initial), tuple(map(tuple, bounds)), physics, words),
    )


def user_signature(ue) -> Signature:
    """The signature of a ``UserEffect``."""
    names = list(ue.params)
    words = (f"User effect {ue.id} ({ue.physics or 'no physics given'}): {ue.expression} enters as "
             f"{ue.enters}")
    return generic_signature(ue.id, (ue.kind,), names, [ue.params[k] for k in names],
                             [ue.bounds[k] for k in names], ue.physics, words)


def plugin_signature(edef, rig) -> Signature | None:
    """A generic signature from a plugin's ``ParamDef`` s; None if a parameter is a list."""
    if any(p.size is not None for p in edef.params):
        return None
    bounds = [p.bounds(rig) for p in edef.params]
    init = [0.5 * (lo + hi) if lo > 0 or hi < 0 else 0.1 * max(abs(lo), abs(hi)) for lo, hi in bounds]
    return generic_signature(edef.id, edef.kinds, [p.name for p in edef.params], init, bounds, edef.physics,
                             f"Plugin effect {edef.id}: {edef.physics}")
