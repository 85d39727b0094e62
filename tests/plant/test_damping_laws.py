"""How structural damping spreads over the modes: ``arm.damping_law = "modal" | "kelvin-voigt"``.

Reference: the continuum Euler–Bernoulli arm (``continuum.py``) with a Kelvin–Voigt material,
EI → EI(1 + βs), whose β = 2ζ₁/ω₁ is computed from the continuum's own first root, not from our model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from plant.effects.base import ArmTruth
from plant.errors import RigError
from plant.flexarm.kernel import build_arm_plant
from plant.rig import dumps_rig, load_rig, loads_rig, with_values

from continuum import continuum_det, secant_root

RIG = load_rig("flexarm-default")


def kv(rig=RIG, modes: int = 8):
    return replace(rig, arm=replace(rig.arm, damping_law="kelvin-voigt"), model=replace(rig.model, modes=modes))


def kernel_roots(rig, ratio: float) -> np.ndarray:
    """The first two elastic roots s (1/s) of the simulator's exactly integrated linear part."""
    p = build_arm_plant(rig, ArmTruth(damping_ratio=ratio))
    hs = p.h / int(p.params.ip[7])
    lam = np.log(np.linalg.eigvals(p.params.E_full).astype(complex)) / hs
    lam = lam[np.imag(lam) > 1.0]
    return lam[np.argsort(np.imag(lam))][:2]


def test_the_law_is_a_rig_key_with_a_clear_error():
    assert RIG.arm.damping_law == "modal" and "damping_law" not in dumps_rig(RIG)
    r = with_values(RIG, {"arm.damping_law": "kelvin-voigt"})
    assert r.arm.damping_law == "kelvin-voigt" and loads_rig(dumps_rig(r)) == r
    with pytest.raises(RigError) as e:
        with_values(RIG, {"arm.damping_law": "rayleigh"})
    assert all(w in str(e.value) for w in ("arm.damping_law", "rayleigh", "'modal'", "'kelvin-voigt'"))


def test_kelvin_voigt_is_the_viscoelastic_continuum():
    """ratio = ζ of the first released mode; above it ζ grows as ω (ζ₂/ζ₁ = ω₂/ω₁ ≈ 2.67 here). The
    simulator's roots equal the viscoelastic continuum's to 1e-6."""
    ratio = 0.004
    rig = kv()
    w1 = abs(secant_root(lambda s: continuum_det(s, rig, lambda s: 0.0 * s), 2j * np.pi * 9.4))
    beta = 2 * ratio / w1
    roots = kernel_roots(rig, ratio)
    for lam in roots:
        s = secant_root(lambda s: continuum_det(s, rig, lambda s: 0.0 * s, viscoelastic=beta), lam)
        assert abs(lam - s) < 1e-6 * abs(s), (lam, s)
    z = -roots.real / np.abs(roots)
    assert z[0] == pytest.approx(ratio, rel=1e-4)
    assert z[1] / z[0] == pytest.approx(np.abs(roots[1]) / np.abs(roots[0]), rel=1e-3)
    assert 2.5 < z[1] / z[0] < 2.8


def test_modal_gives_every_released_mode_the_same_ratio():
    z = kernel_roots(replace(RIG, model=replace(RIG.model, modes=8)), 0.004)
    z = -z.real / np.abs(z)
    assert z == pytest.approx([0.004, 0.004], rel=1e-6)
