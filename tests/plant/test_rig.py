"""Rig files (plant/rig.py) against the contract of shared/spec/rig-and-data.md §1–2.

The built-in rigs carry exactly the spec's values; load → dump → load is the
identity and keeps extra keys and tables; every bad file gives one RigError
naming the key, the value and the rule; random mutations of valid documents
give a valid rig or a RigError, never anything else.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant.errors import RigError
from plant.rig import (
    ArmSensors, Beam, FlexArmRig, Gauges, Hub, ModelOptions, Motor, Sampling, ScaraLimits, ScaraLink,
    ScaraQuill, ScaraRig, ScaraSensors, Tip, builtin_rig_names, builtin_rig_path, dumps_rig, load_rig,
    loads_rig, parse_rig, rig_digest, rig_to_dict, with_values,
)
from plant.tomlio import dumps_toml

# the contract as the project keeps it (docs/spec/ is a copy of shared/spec/rig-and-data.md)
SPEC = Path(__file__).resolve().parents[2] / "docs" / "spec" / "rig-and-data.md"
FLEX_TEXT = builtin_rig_path("flexarm-default").read_text(encoding="utf-8")
SCARA_TEXT = builtin_rig_path("chula2-default").read_text(encoding="utf-8")


def flex_doc() -> dict:
    return tomllib.loads(FLEX_TEXT)


def scara_doc() -> dict:
    return tomllib.loads(SCARA_TEXT)


# --------------------------------------------------------------------------- built-in rigs
def test_builtin_names():
    assert {"flexarm-default", "chula2-default"} <= set(builtin_rig_names())


def test_flexarm_default_has_the_spec_values():
    r = load_rig("flexarm-default")
    assert isinstance(r, FlexArmRig)
    assert (r.name, r.kind) == ("flexarm-default", "flexible_arm")
    assert r.arm == Beam(length=0.9, width=0.05, thickness=0.003, youngs_modulus=69e9, density=2700.0)
    assert r.hub == Hub(inertia=2.5e-3)
    assert r.tip == Tip(mass=0.1, inertia=2.0e-5)
    assert r.motor == Motor(torque_constant=0.1186, back_emf_constant=0.1184, resistance=0.62,
                            inductance=7.0e-4, peak_torque=5.08, continuous_torque=1.096,
                            friction_torque_max=0.0565, rotor_inertia=None, model="0643-33-004")
    assert r.gauges == Gauges(positions=(0.05, 0.25, 0.50))
    assert r.sensors == ArmSensors(encoder_counts=16384, tach_noise=0.15, strain_noise=1.5e-6)
    assert r.model == ModelOptions(modes=2, boundary="pinned-free")  # chosen: the file says "auto"
    assert r.sampling == Sampling(rate=1000.0)
    assert r.channels == ("torque", "theta", "theta_dot", "eps1", "eps2", "eps3")
    assert r.input_channels == ("torque",)


def test_flexarm_derived_quantities():
    r = load_rig("flexarm-default")
    w, t = 0.05, 0.003
    assert r.arm.area == pytest.approx(w * t)
    assert r.arm.second_moment == pytest.approx(w * t**3 / 12)
    assert r.arm.rho_a == pytest.approx(2700.0 * w * t)
    assert r.arm.ei == pytest.approx(69e9 * w * t**3 / 12)
    assert r.arm.mass == pytest.approx(2700.0 * w * t * 0.9)
    assert r.sensors.encoder_step == pytest.approx(2 * math.pi / 16384)   # spec: quantised to 2π/16384
    assert r.sampling.period == pytest.approx(1e-3)


def test_chula2_default_has_the_spec_values():
    r = load_rig("chula2-default")
    assert isinstance(r, ScaraRig)
    assert (r.name, r.kind) == ("chula2-default", "scara")
    assert r.link1 == ScaraLink(length=0.7, mass=8.0, com=0.35, inertia=0.327, end_mass=6.0)
    assert r.link2 == ScaraLink(length=0.4, mass=4.0, com=0.20, inertia=0.0533, end_mass=5.0)
    assert r.link3 == ScaraQuill(mass=2.0, stroke=0.5, inertia=0.0)
    assert r.limits == ScaraLimits(theta1=(-2.356, 2.356), theta2=(-1.571, 1.571), tau1=300.0, tau2=100.0,
                                   f3=500.0)
    assert r.sampling == Sampling(rate=1000.0)
    assert r.gravity == 9.81
    assert r.sensors == ScaraSensors()
    assert r.channels == ("tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot", "d3_dot")
    assert r.input_channels == ("tau1", "tau2", "f3")


def _spec_blocks() -> dict[str, str]:
    text = SPEC.read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    return {tomllib.loads(b)["rig"]["name"]: b for b in blocks}


@pytest.mark.parametrize("name", ["flexarm-default", "chula2-default"])
def test_builtin_rig_equals_the_spec_document(name):
    """The TOML printed in the spec and the shipped file describe the same rig, key for key.

    Except the nominal structure: the spec's block pins 2 clamped-free modes; the
    shipped file leaves it to ``plant.flexarm.structure`` (issue 14), which picks
    the exact hub-free (pinned-free) modes.
    """
    doc = tomllib.loads(_spec_blocks()[name])
    if "model" in doc:
        doc["model"] = {"modes": "auto", "boundary": "auto"}
    from_spec = parse_rig(doc)
    shipped = load_rig(name)
    assert shipped == from_spec
    assert rig_to_dict(shipped) == rig_to_dict(from_spec)
    assert rig_digest(shipped) == rig_digest(from_spec)


def test_rigs_are_immutable():
    r = load_rig("flexarm-default")
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.arm.length = 1.0  # type: ignore[misc]
    r2 = loads_rig(FLEX_TEXT + "\n[notes]\nwho = 'lab'\n")
    with pytest.raises(TypeError):
        r2.extras["notes"]["who"] = "x"  # type: ignore[index]


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", ["flexarm-default", "chula2-default"])
def test_load_dump_load_is_the_identity(name):
    r = load_rig(name)
    text = dumps_rig(r)
    r2 = loads_rig(text)
    assert r2 == r
    assert rig_to_dict(r2) == rig_to_dict(r)
    assert dumps_rig(r2) == text
    assert rig_digest(r2) == rig_digest(r)


TOP = 'comment = "kept at the top level"\n'  # before the first table, or TOML puts it in that table
EXTRAS = '''
[notes]
built = 2019
people = ["A", "B"]
calibrated = 2024-03-01T09:30:00Z
day = 2024-03-01
at = 07:45:00.5
"quoted key é" = "unicode ✓ and a DEL \\u007f"

[empty]

[calibration.gauge1]
gain = 2.1
offset = -3e-6

[[runs]]
id = 1
[[runs]]
id = 2
label = "second"
'''


@pytest.mark.parametrize("text", [FLEX_TEXT, SCARA_TEXT], ids=["flexarm", "scara"])
def test_extra_keys_and_tables_are_kept(text):
    # an extra key in a known table and one in [rig] too
    text = TOP + text.replace("[sampling]", "[sampling]\nclock = \"ptp\"", 1).replace(
        "[rig]", "[rig]\nowner = \"lab 3\"", 1) + EXTRAS
    r = loads_rig(text)
    ex = r.extras
    assert ex["comment"] == "kept at the top level"
    assert ex["rig"]["owner"] == "lab 3"
    assert ex["sampling"]["clock"] == "ptp"
    assert ex["notes"]["built"] == 2019
    assert ex["notes"]["calibrated"] == dt.datetime(2024, 3, 1, 9, 30, tzinfo=dt.timezone.utc)
    assert ex["notes"]["at"] == dt.time(7, 45, 0, 500000)
    assert ex["notes"]["quoted key é"] == "unicode ✓ and a DEL \x7f"
    assert dict(ex["empty"]) == {}
    assert ex["calibration"]["gauge1"]["gain"] == 2.1
    assert [dict(x) for x in ex["runs"]] == [{"id": 1}, {"id": 2, "label": "second"}]
    # the typed values ignore the extras ...
    assert r == loads_rig(SCARA_TEXT if r.kind == "scara" else FLEX_TEXT)
    # ... and the round trip keeps every one of them, exactly
    text2 = dumps_rig(r)
    r2 = loads_rig(text2)
    assert rig_to_dict(r2) == rig_to_dict(r)
    assert dumps_rig(r2) == text2
    full = tomllib.loads(text)
    again = tomllib.loads(text2)
    for key in ("comment", "notes", "empty", "calibration", "runs"):
        assert again[key] == full[key]


def test_digest_ignores_formatting_but_not_values():
    r = load_rig("flexarm-default")
    reformatted = "\n".join(line.split("#")[0].rstrip() for line in FLEX_TEXT.splitlines()
                            if not line.startswith("#"))
    assert rig_digest(loads_rig(reformatted)) == rig_digest(r)
    assert re.fullmatch(r"[0-9a-f]{16}", rig_digest(r))
    assert rig_digest(with_values(r, {"tip.mass": 0.13})) != rig_digest(r)


def test_load_rig_from_a_path(tmp_path):
    p = tmp_path / "my-arm.toml"
    p.write_text(FLEX_TEXT.replace('name = "flexarm-default"', 'name = "my-arm"'), encoding="utf-8")
    r = load_rig(p)
    assert r.name == "my-arm"
    assert r == dataclasses.replace(load_rig("flexarm-default"), name="my-arm")
    assert load_rig(str(p)) == r


# --------------------------------------------------------------------------- with_values
def test_with_values_replaces_and_keeps_the_rest():
    r = loads_rig(FLEX_TEXT + "\n[notes]\nwho = 'lab'\n")
    r2 = with_values(r, {"tip.mass": 0.13, "model.modes": 3})
    assert r2.tip.mass == 0.13 and r2.model.modes == 3
    assert r2.arm == r.arm and r2.motor == r.motor and r2.gauges == r.gauges
    assert r2.extras["notes"]["who"] == "lab"
    assert r.tip.mass == 0.1 and r.model.modes == 2  # the original is untouched


@pytest.mark.parametrize("updates, key", [
    ({"arm.length": -1.0}, "arm.length"),
    ({"gauges.positions": [0.1, 2.0]}, "gauges.positions[1]"),
    ({"model.modes": 0}, "model.modes"),
    ({"model.boundary": "free-free"}, "model.boundary"),
    ({"tip.mass": float("nan")}, "tip.mass"),
    ({"arm": 1.0}, "arm"),
])
def test_with_values_revalidates(updates, key):
    with pytest.raises(RigError) as ei:
        with_values(load_rig("flexarm-default"), updates)
    assert ei.value.key == key


def test_with_values_on_a_scalar_extra_is_a_rig_error():
    r = loads_rig(FLEX_TEXT.replace("[rig]", "note = 1\n\n[rig]", 1))
    with pytest.raises(RigError) as ei:
        with_values(r, {"note.x": 2})
    assert ei.value.key == "note"


def test_with_values_checks_limits_of_a_scara():
    with pytest.raises(RigError) as ei:
        with_values(load_rig("chula2-default"), {"limits.theta1": [1.0, -1.0]})
    assert ei.value.key == "limits.theta1"


# --------------------------------------------------------------------------- bad files
def _set(doc: dict, dotted: str, value) -> dict:
    sec, _, key = dotted.partition(".")
    doc.setdefault(sec, {})[key] = value
    return doc


def _drop(doc: dict, dotted: str) -> dict:
    sec, _, key = dotted.partition(".")
    if key:
        del doc[sec][key]
    else:
        del doc[sec]
    return doc


# (document, edit, expected key, expected value, words of the rule)
BAD = [
    ("flex", lambda d: _set(d, "arm.length", 0.0), "arm.length", 0.0, "> 0"),
    ("flex", lambda d: _set(d, "arm.length", -0.9), "arm.length", -0.9, "> 0"),
    ("flex", lambda d: _set(d, "arm.thickness", -3e-3), "arm.thickness", -3e-3, "> 0"),
    ("flex", lambda d: _set(d, "hub.inertia", 0), "hub.inertia", 0, "> 0"),
    ("flex", lambda d: _set(d, "tip.mass", -0.1), "tip.mass", -0.1, ">= 0"),
    ("flex", lambda d: _set(d, "gauges.positions", [0.05, 0.25, 1.2]), "gauges.positions[2]", 1.2,
     "beyond the beam"),
    ("flex", lambda d: _set(d, "gauges.positions", [0.25, 0.05]), "gauges.positions", [0.25, 0.05],
     "increasing"),
    ("flex", lambda d: _set(d, "gauges.positions", []), "gauges.positions", [], "non-empty list"),
    ("flex", lambda d: _set(d, "model.modes", 0), "model.modes", 0, "between 1 and 10 modes"),
    ("flex", lambda d: _set(d, "model.modes", -2), "model.modes", -2, "between 1 and 10 modes"),
    ("flex", lambda d: _set(d, "model.modes", 2.0), "model.modes", 2.0, "integer"),
    ("flex", lambda d: _set(d, "model.modes", 11), "model.modes", 11, "between 1 and 10"),
    ("flex", lambda d: _set(d, "rig.kind", "delta_robot"), "rig.kind", "delta_robot", "unknown kind"),
    ("flex", lambda d: _set(d, "model.boundary", "clamped-clamped"), "model.boundary", "clamped-clamped",
     "unknown boundary"),
    ("scara", lambda d: _set(d, "limits.theta1", [1, -1]), "limits.theta1", [1, -1],
     "min 1 is greater than max -1"),
    ("scara", lambda d: _set(d, "limits.theta2", [0.5]), "limits.theta2", [0.5], "[min, max]"),
    ("scara", lambda d: _set(d, "link1.com", 0.8), "link1.com", 0.8, "beyond the link"),
    ("scara", lambda d: _set(d, "limits.f3", 10.0), "limits.f3", 10.0, "weight"),
    ("flex", lambda d: _drop(d, "arm.length"), "arm.length", None, "missing"),
    ("flex", lambda d: _drop(d, "hub"), "[hub]", None, "required"),
    ("flex", lambda d: _drop(d, "rig.name"), "rig.name", None, "missing"),
    ("flex", lambda d: _drop(d, "rig.kind"), "rig.kind", None, "must be one of"),
    ("flex", lambda d: _drop(d, "rig"), "[rig]", None, "required"),
    ("scara", lambda d: _drop(d, "link3"), "[link3]", None, "required"),
    ("scara", lambda d: _drop(d, "limits.tau2"), "limits.tau2", None, "missing"),
    ("flex", lambda d: _set(d, "arm.length", "0.9"), "arm.length", "0.9", "number"),
    ("flex", lambda d: _set(d, "arm.length", True), "arm.length", True, "number"),
    ("flex", lambda d: _set(d, "hub.inertia", [2.5e-3]), "hub.inertia", [2.5e-3], "number"),
    ("flex", lambda d: _set(d, "arm.density", float("inf")), "arm.density", float("inf"), "finite"),
    ("flex", lambda d: _set(d, "arm.length", 10**400), "arm.length", 10**400, "finite"),
    ("flex", lambda d: _set(d, "sensors.encoder_counts", 1.5), "sensors.encoder_counts", 1.5, "integer"),
    ("flex", lambda d: _set(d, "rig.name", ""), "rig.name", "", "non-empty string"),
    ("flex", lambda d: d.update(tip=5.0) or d, "tip", 5.0, "must be a table"),
    ("flex", lambda d: d.update(model=[{"modes": 2}]) or d, "model", [{"modes": 2}], "must be a table"),
    ("flex", lambda d: _set(d, "motor.continuous_torque", 6.0), "motor.continuous_torque", 6.0,
     "peak_torque"),
]


@pytest.mark.parametrize("which, edit, key, value, rule", BAD, ids=[f"{b[2]}={b[3]!r:.20}" for b in BAD])
def test_bad_document_gives_one_rig_error_naming_key_value_rule(which, edit, key, value, rule):
    doc = edit(flex_doc() if which == "flex" else scara_doc())
    with pytest.raises(RigError) as ei:
        parse_rig(doc, source="bad.toml")
    e = ei.value
    msg = str(e)
    assert e.key == key and key in msg
    assert rule in msg
    assert msg.startswith("bad.toml: ")
    assert "\n" not in msg
    if value is None:
        assert e.value is None and "missing" in msg
    else:
        assert e.value == value and repr(value) in msg
    # the same file as text gives the same error
    with pytest.raises(RigError) as ei2:
        loads_rig(dumps_toml(doc), source="bad.toml")
    assert str(ei2.value) == msg


def test_invalid_toml_names_the_line():
    text = FLEX_TEXT.replace("length = 0.9 ", "length = = 0.9 ", 1)
    lineno = next(i for i, ln in enumerate(text.splitlines(), 1) if "= = 0.9" in ln)
    with pytest.raises(RigError) as ei:
        loads_rig(text, source="arm.toml")
    msg = str(ei.value)
    assert ei.value.key == f"line {lineno}"
    assert "length = = 0.9" in msg and "not valid TOML" in msg and msg.startswith("arm.toml: ")
    assert "missing" not in msg


def test_unreadable_files_are_rig_errors(tmp_path):
    with pytest.raises(RigError, match="no such file and no built-in rig"):
        load_rig(tmp_path / "nope.toml")
    with pytest.raises(RigError, match="flexarm-default"):  # the error lists the built-in rigs
        load_rig("no-such-rig")
    with pytest.raises(RigError, match="cannot be read"):
        load_rig(tmp_path)  # a directory
    binary = tmp_path / "x.toml"
    binary.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(RigError, match="UTF-8"):
        load_rig(binary)


def test_error_names_the_source_file(tmp_path):
    p = tmp_path / "arm.toml"
    p.write_text(FLEX_TEXT.replace('modes = "auto" ', "modes = 0 ", 1), encoding="utf-8")
    with pytest.raises(RigError) as ei:
        load_rig(p)
    assert str(ei.value).startswith(f"{p}: model.modes = 0: ")


# --------------------------------------------------------------------------- TOML writer
_FINITE = st.floats(allow_nan=False, allow_infinity=True)
_TZ = st.builds(lambda m: dt.timezone(dt.timedelta(minutes=m)), st.integers(-23 * 60 - 59, 23 * 60 + 59))
SCALARS = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1), _FINITE, st.booleans(), st.text(max_size=12),
    # tomllib never sets fold, so neither do we (it shows in repr, not in ==)
    st.datetimes(timezones=st.none() | _TZ).map(lambda d: d.replace(fold=0)), st.dates(),
    st.times().map(lambda t: t.replace(fold=0)),
)
KEYS = st.text(max_size=8)
VALUES = st.recursive(SCALARS, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(KEYS, kids, max_size=3),
                      max_leaves=8)


@given(st.dictionaries(KEYS, VALUES | st.dictionaries(KEYS, VALUES, max_size=4), max_size=5))
@settings(max_examples=150, deadline=None)
def test_toml_writer_round_trips_anything_tomllib_reads(doc):
    text = dumps_toml(doc)
    assert tomllib.loads(text) == doc
    assert dumps_toml(tomllib.loads(text)) == text


def test_toml_writer_float_edge_cases():
    doc = {"a": {"nan": float("nan"), "inf": float("inf"), "ninf": float("-inf"), "z": -0.0,
                 "tiny": 5e-324, "big": 1.7976931348623157e308}}
    back = tomllib.loads(dumps_toml(doc))["a"]
    assert math.isnan(back["nan"]) and back["inf"] == math.inf and back["ninf"] == -math.inf
    assert math.copysign(1.0, back["z"]) == -1.0
    assert back["tiny"] == 5e-324 and back["big"] == 1.7976931348623157e308


# --------------------------------------------------------------------------- mutation fuzz
def _paths(doc: dict) -> list[str]:
    out = []
    for sec, tab in doc.items():
        out.append(sec)
        if isinstance(tab, dict):
            out.extend(f"{sec}.{k}" for k in tab)
    return out


@st.composite
def mutated_docs(draw):
    doc = copy.deepcopy(draw(st.sampled_from([tomllib.loads(FLEX_TEXT), tomllib.loads(SCARA_TEXT)])))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["drop", "replace", "replace", "add"]))
        paths = _paths(doc)
        if op in ("drop", "replace") and paths:
            path = draw(st.sampled_from(paths))
            sec, _, key = path.partition(".")
            if op == "drop":
                _drop(doc, path)
            elif key:
                doc[sec][key] = draw(VALUES)
            else:
                doc[sec] = draw(VALUES | st.dictionaries(KEYS, VALUES, max_size=3))
        else:
            sec = draw(st.sampled_from(list(doc) + ["junk"]) | KEYS)
            tab = doc.setdefault(sec, {})
            if isinstance(tab, dict):
                tab[draw(KEYS)] = draw(VALUES)
            else:
                doc[sec] = draw(VALUES)
    return doc


def _check_valid(r):
    text = dumps_rig(r)
    r2 = loads_rig(text)
    assert r2 == r and type(r2) is type(r)
    assert dumps_rig(r2) == text  # extras included (compared as text: NaN-safe)
    assert rig_digest(r2) == rig_digest(r)


@given(mutated_docs())
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_mutated_documents_give_a_rig_or_a_rig_error(doc):
    try:
        r = parse_rig(doc)
    except RigError as e:
        msg = str(e)
        assert e.key and e.key in msg and e.rule in msg and "\n" not in msg
        outcome = msg
    else:
        assert isinstance(r, (FlexArmRig, ScaraRig))
        _check_valid(r)
        outcome = dumps_rig(r)
    # the document written as TOML text and read back behaves identically
    try:
        again = dumps_rig(loads_rig(dumps_toml(doc)))
    except RigError as e:
        again = str(e)
    assert again == outcome


@given(st.sampled_from(["flexarm-default", "chula2-default"]), st.data())
@settings(max_examples=200, deadline=None)
def test_with_values_gives_a_valid_rig_or_a_rig_error(name, data):
    r = load_rig(name)
    path = data.draw(st.sampled_from([p for p in _paths(rig_to_dict(r)) if "." in p]))
    value = data.draw(VALUES)
    try:
        r2 = with_values(r, {path: value})
    except RigError as e:
        assert e.key in str(e)
        return
    _check_valid(r2)
    sec, _, key = path.partition(".")
    assert rig_to_dict(r2)[sec][key] == value


# --------------------------------------------------------------------------- nominal structure (issue 14)
def test_structure_default_is_pinned_free_and_a_file_may_pin_it():
    """Left out or "auto": 2 pinned-free modes; a value in the file is kept and marked pinned, and survives a dump."""
    doc = tomllib.loads(FLEX_TEXT)
    for model in ({}, {"modes": "auto", "boundary": "auto"}):
        doc["model"] = model
        r = parse_rig(doc)
        assert (r.model.modes, r.model.boundary, r.model.pinned) == (2, "pinned-free", ())
        assert "model" not in rig_to_dict(r) and loads_rig(dumps_rig(r)) == r
    doc["model"] = {"boundary": "clamped-free"}
    r = parse_rig(doc)
    assert (r.model.modes, r.model.boundary, r.model.pinned) == (2, "clamped-free", ("boundary",))
    assert rig_to_dict(r)["model"] == {"boundary": "clamped-free"} and loads_rig(dumps_rig(r)) == r
    doc["model"] = {"modes": 4}
    r = parse_rig(doc)
    assert (r.model.modes, r.model.boundary, r.model.pinned) == (4, "pinned-free", ("modes",))
    # a correction keeps the reader's choice a choice
    assert with_values(r, {"tip.mass": 0.11}).model == r.model


@pytest.mark.parametrize("model, key", [({"modes": "three"}, "model.modes"), ({"modes": 11}, "model.modes"),
                                        ({"boundary": "free-free"}, "model.boundary")])
def test_structure_bad_values_are_named(model, key):
    doc = tomllib.loads(FLEX_TEXT)
    doc["model"] = model
    with pytest.raises(RigError, match=key):
        parse_rig(doc)
