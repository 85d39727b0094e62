"""Every rig key has a range with a unit; a value outside it is refused when the file is read.

The property tests build a rig document from a built-in rig, replace one key by a
generated number and compare the validator's verdict with the range table read
as plain data (``lo <= v <= hi``), so a value at, inside or beyond either bound is
judged by the table and nothing else.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.errors import RigError
from plant.rig import RANGES, load_rig, parse_rig, rig_to_dict

ARM, SCARA = load_rig("flexarm-default"), load_rig("chula2-default")
SCARA_SECTIONS = {"link1", "link2", "link3", "limits", "environment"}
SCARA_ONLY = {"sensors.velocity_noise", "sensors.d3_resolution"}


def base_doc(key: str) -> dict:
    sec = key.partition(".")[0]
    rig = SCARA if sec in SCARA_SECTIONS or key in SCARA_ONLY else ARM
    return rig_to_dict(rig)


def place(doc: dict, key: str, v: float) -> dict:
    sec, _, k = key.partition(".")
    old = doc.get(sec, {}).get(k)
    if isinstance(old, list) and len(old) == 2 and sec == "limits":
        v = [v, v]
    elif isinstance(old, list) or key == "gauges.positions":
        v = [v]
    elif key in ("sensors.encoder_counts", "model.modes"):
        v = int(v)
    doc.setdefault(sec, {})[k] = v
    return doc


def verdict(key: str, v: float):
    """None if accepted, else the RigError."""
    try:
        parse_rig(place(base_doc(key), key, v))
    except RigError as exc:
        return exc
    return None


KEYS = sorted(RANGES)


@pytest.mark.parametrize("name", ["flexarm-default", "chula2-default"])
def test_built_in_rigs_are_inside_every_range(name):
    assert parse_rig(rig_to_dict(load_rig(name))) == load_rig(name)


def test_the_reported_sampling_rate_is_refused_naming_key_value_unit_and_range():
    exc = verdict("sampling.rate", 1e12)
    assert exc is not None and exc.key == "sampling.rate" and exc.value == 1e12
    assert "Hz" in str(exc) and "between 1 and 20000" in str(exc)


@pytest.mark.parametrize("key", KEYS)
def test_every_range_has_a_unit_or_is_dimensionless_by_design(key):
    r = RANGES[key]
    assert r.lo <= r.hi and math.isfinite(r.lo) and math.isfinite(r.hi)
    assert r.unit or key == "sensors.strain_noise"   # strain is a ratio (m/m)


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(KEYS), v=st.floats(allow_nan=False, allow_infinity=False, width=64))
def test_outside_the_range_is_refused_by_its_own_rule(key, v):
    r = RANGES[key]
    if key in ("sensors.encoder_counts", "model.modes"):
        v = float(int(max(min(v, 2.0**62), -2.0**62)))
    if r.lo <= v <= r.hi:
        exc = verdict(key, v)
        # inside the range: accepted, or refused by a rule of another kind (e.g. gauges beyond the
        # beam, continuous above peak torque), never by the range
        assert exc is None or "must be between" not in exc.rule, exc
    else:
        exc = verdict(key, v)
        assert exc is not None, f"{key} = {v} accepted outside [{r.lo}, {r.hi}]"
        if "must be between" in exc.rule:   # the kind's rule (> 0, >= 0) may speak first
            assert exc.key.startswith(key) and r.unit in str(exc) and f"{r.hi:g}" in str(exc)


@settings(max_examples=200, deadline=None)
@given(key=st.sampled_from(KEYS),
       frac=st.floats(min_value=0.0, max_value=1.0))
def test_every_value_inside_a_range_passes_the_range(key, frac):
    r = RANGES[key]
    v = r.lo + frac * (r.hi - r.lo)
    exc = verdict(key, v)
    assert exc is None or "must be between" not in exc.rule, exc


@pytest.mark.parametrize("bad", [True, "1000", float("nan"), float("inf"), -float("inf"), 10**400])
def test_non_numbers_and_non_finite_are_refused(bad):
    doc = rig_to_dict(ARM)
    doc["sampling"]["rate"] = bad
    with pytest.raises(RigError) as e:
        parse_rig(doc)
    assert e.value.key == "sampling.rate"
