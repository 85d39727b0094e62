"""Measurement files (plant/measurement.py) against shared/spec/rig-and-data.md §1–2.

Round trips keep values (to the printed precision), metadata and extra
columns; every problem is a MeasurementError naming the 1-based line and the
column; ``check_against_rig`` refuses records that cannot come from the rig;
fuzzed text never raises anything but MeasurementError.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from plant.errors import MeasurementError
from plant.measurement import (
    ARM_REQUIRED, SCARA_REQUIRED, Record, check_against_rig, parse_csv, read_csv, record_from_arrays,
    required_columns,
)
from plant.rig import load_rig, with_values

ARM = load_rig("flexarm-default")
SCARA = load_rig("chula2-default")


def printed(v: np.ndarray, fmt: str) -> np.ndarray:
    """What a value is after being printed with ``fmt`` and read back."""
    return np.array([float(fmt % x) for x in v])


def arm_record(n: int = 50, rate: float = 1000.0, t0: float = 0.0, **extra) -> Record:
    t = t0 + np.arange(n) / rate
    s = np.sin(2 * np.pi * 3 * t)
    cols = {"torque": 0.3 * s, "theta": 0.1 * s, "theta_dot": 0.6 * np.cos(t), "eps1": 1e-5 * s,
            "eps2": 5e-6 * s, "eps3": -2e-6 * s}
    cols.update(extra)
    return record_from_arrays(t, cols, {"rig": "flexarm-default", "kind": "flexible_arm"})


def scara_record(n: int = 50, rate: float = 1000.0) -> Record:
    t = np.arange(n) / rate
    cols = {c: 0.01 * (j + 1) * np.cos(t) for j, c in enumerate(SCARA_REQUIRED[1:])}
    cols["f3"] = np.full(n, 19.62)
    return record_from_arrays(t, cols)


# --------------------------------------------------------------------------- round trip
def test_write_read_round_trip(tmp_path):
    rec = arm_record(200, motor_current=np.linspace(-1, 1, 200), q1=np.linspace(0, 1e-3, 200))
    p = tmp_path / "run.csv"
    rec.write_csv(p, extra_meta={"operator": "lab 3", "note": "first run"})
    back = read_csv(p)
    np.testing.assert_array_equal(back.t, printed(rec.t, "%.16g"))
    assert list(back.columns) == list(rec.columns)  # order kept, extra columns kept
    for c in rec.columns:
        np.testing.assert_array_equal(back[c], printed(rec[c], "%.10g"))
    assert back.meta == {"rig": "flexarm-default", "kind": "flexible_arm", "operator": "lab 3",
                         "note": "first run"}
    assert back.kind == "flexible_arm" and back.n == 200
    assert back.rate == pytest.approx(1000.0)
    # a second round trip is exact, text for text
    assert back.to_csv_text() == p.read_text(encoding="utf-8")


def test_file_layout_is_the_spec_one():
    text = arm_record(3).to_csv_text()
    lines = text.splitlines()
    assert lines[:2] == ["# rig: flexarm-default", "# kind: flexible_arm"]
    assert lines[2] == "t,torque,theta,theta_dot,eps1,eps2,eps3"
    assert len(lines) == 6 and all(len(ln.split(",")) == 7 for ln in lines[3:])
    assert lines[3].split(",")[0] == "0" and lines[4].split(",")[0] == "0.001"


def test_comments_are_ignored_and_metadata_kept():
    text = ("# armlab measurement\n"
            "#   rig:   flexarm-default  \n"
            "# this line: is a comment, not metadata (its key has a space)\n"
            "#\n"
            "\n"
            "t,torque,theta,theta_dot,eps1,eps2,eps3,extra\n"
            "0,0,0,0,0,0,0,7\n"
            "\n"
            "0.001,0.1,0,0,1e-6,0,0,8\n")
    rec = parse_csv(text)
    assert rec.meta == {"rig": "flexarm-default"}
    assert rec.n == 2 and list(rec.columns) == ["torque", "theta", "theta_dot", "eps1", "eps2", "eps3", "extra"]
    assert rec["extra"].tolist() == [7.0, 8.0]
    assert rec.kind == "flexible_arm"


def test_absolute_times_survive_the_round_trip():
    """t starts anywhere (spec): an epoch timestamp at 1 kHz stays increasing and uniform."""
    rec = arm_record(100, t0=1.7e9)
    back = parse_csv(rec.to_csv_text())
    assert np.all(np.diff(back.t) > 0)
    np.testing.assert_allclose(np.diff(back.t), 1e-3, atol=2e-6)
    np.testing.assert_allclose(back.t, rec.t, atol=1e-6, rtol=0)


def test_metadata_with_line_breaks_cannot_corrupt_the_file():
    rec = arm_record(5)
    text = rec.to_csv_text(extra_meta={"note": "line one\r\nline two\rthree\u2028four", "multi\nkey": "v"})
    back = parse_csv(text)
    assert back.meta["note"] == "line one line two three four"
    assert back.n == 5 and list(back.columns) == list(rec.columns)


@pytest.mark.parametrize("bad", ["", " padded", "a,b", "two\nlines", "t"])
def test_unwritable_column_names_are_refused(bad):
    rec = record_from_arrays(np.arange(3) * 1e-3, {bad: np.zeros(3)})
    with pytest.raises(MeasurementError) as ei:
        rec.to_csv_text()
    assert ei.value.column == bad


def test_crlf_and_byte_order_mark(tmp_path):
    text = "# rig: x\r\nt,theta\r\n0,1\r\n0.001,2\r\n"
    assert parse_csv(text).meta == {"rig": "x"}
    p = tmp_path / "excel.csv"
    p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    rec = read_csv(p)
    assert rec["theta"].tolist() == [1.0, 2.0]


# --------------------------------------------------------------------------- errors
HEADER = "t,torque,theta,theta_dot,eps1,eps2,eps3"
GOOD_ROWS = ["0,0,0,0,0,0,0", "0.001,0.1,0,0,0,0,0", "0.002,0.1,0,0,0,0,0", "0.003,0.1,0,0,0,0,0"]


def csv_with(row_index: int | None = None, row: str | None = None, *, rows=None, pre="# rig: a\n# kind: b\n"):
    """A valid file with two metadata lines, the header on line 3 and data from line 4."""
    rows = list(GOOD_ROWS if rows is None else rows)
    if row_index is not None:
        rows[row_index] = row
    return pre + HEADER + "\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize("row_index, row, line, column, words", [
    (1, "0.001,0.1,abc,0,0,0,0", 5, "theta", "'abc' is not a number"),
    (2, "0.002,0.1,0,,0,0,0", 6, "theta_dot", "'' is not a number"),
    (0, "0,0,0,0,0,0", 4, None, "6 fields, the header has 7"),
    (3, "0.003,0.1,0,0,0,0,0,9", 7, None, "8 fields, the header has 7"),
    (2, "0.002,0.1,0,0,nan,0,0", 6, "eps1", "not a finite number"),
    (1, "0.001,inf,0,0,0,0,0", 5, "torque", "not a finite number"),
    (3, "0.003,0.1,0,0,0,0,-inf", 7, "eps3", "not a finite number"),
    (1, "0.001,1e400,0,0,0,0,0", 5, "torque", "not a finite number"),
    (2, "0.001,0.1,0,0,0,0,0", 6, "t", "time not increasing"),
    (2, "0.0005,0.1,0,0,0,0,0", 6, "t", "time not increasing"),
    (3, "0.0031,0.1,0,0,0,0,0", 7, "t", "non-uniform time"),
    (1, "0.001,0.1,0,0,0,0,0 # inline", 5, "eps3", "is not a number"),
])
def test_errors_name_line_and_column(row_index, row, line, column, words):
    with pytest.raises(MeasurementError) as ei:
        parse_csv(csv_with(row_index, row), source="run.csv")
    e = ei.value
    assert (e.line, e.column) == (line, column)
    msg = str(e)
    assert words in msg and f"line {line}" in msg and msg.startswith("run.csv, ")
    if column:
        assert repr(column) in msg


def test_blank_lines_count_in_line_numbers():
    rows = ["0,0,0,0,0,0,0", "", "", "0.001,x,0,0,0,0,0"]
    with pytest.raises(MeasurementError) as ei:
        parse_csv(csv_with(rows=rows))
    assert ei.value.line == 7


def test_a_gap_is_non_uniform_time():
    rows = [f"{k * 1e-3:g},0,0,0,0,0,0" for k in (0, 1, 2, 3, 5, 6, 7)]
    with pytest.raises(MeasurementError, match="non-uniform time") as ei:
        parse_csv(csv_with(rows=rows))
    assert (ei.value.line, ei.value.column) == (8, "t")


@pytest.mark.parametrize("text, line, column, words", [
    ("", None, None, "empty or only comments"),
    ("\n  \n\n", None, None, "empty or only comments"),
    ("# rig: x\n# just comments\n", None, None, "empty or only comments"),
    ("# rig: x\nt,theta\n", 2, None, "no data rows"),
    ("# rig: x\ntime,theta\n0,1\n", 2, "t", "missing column 't'"),
    ("t,theta,theta\n0,1,2\n", 1, None, "duplicate column 'theta'"),
    ("t,,theta\n0,1,2\n", 1, None, "empty column name"),
])
def test_file_level_errors(text, line, column, words):
    with pytest.raises(MeasurementError) as ei:
        parse_csv(text)
    assert (ei.value.line, ei.value.column) == (line, column)
    assert words in str(ei.value)


def test_read_csv_errors_name_the_file(tmp_path):
    with pytest.raises(MeasurementError, match="no such file") as ei:
        read_csv(tmp_path / "missing.csv")
    assert ei.value.source == str(tmp_path / "missing.csv")
    with pytest.raises(MeasurementError, match="cannot be read"):
        read_csv(tmp_path)
    p = tmp_path / "latin1.csv"
    p.write_bytes("t,θ\n0,1\n".encode("utf-16"))
    with pytest.raises(MeasurementError, match="UTF-8"):
        read_csv(p)
    q = tmp_path / "bad.csv"
    q.write_text(csv_with(1, "0.001,x,0,0,0,0,0"), encoding="utf-8")
    with pytest.raises(MeasurementError) as ei:
        read_csv(q)
    assert str(ei.value).startswith(f"{q}, line 5, column 'torque': ")


# --------------------------------------------------------------------------- against a rig
def test_matching_records_pass():
    check_against_rig(arm_record(), ARM)
    check_against_rig(arm_record(q1=np.zeros(50), q2=np.zeros(50), other=np.ones(50)), ARM)
    check_against_rig(scara_record(), SCARA)
    assert required_columns(ARM) == ("t", "torque", "theta", "theta_dot", "eps1", "eps2", "eps3")
    assert required_columns(SCARA) == SCARA_REQUIRED


def test_scara_file_against_an_arm_rig():
    with pytest.raises(MeasurementError) as ei:
        check_against_rig(scara_record(), ARM, source="scara.csv")
    msg = str(ei.value)
    assert ei.value.column == "torque"
    assert "'torque'" in msg and "'eps1'" in msg and "looks like a scara record" in msg and "flexible_arm" in msg


def test_arm_file_against_a_scara_rig():
    with pytest.raises(MeasurementError) as ei:
        check_against_rig(arm_record(), SCARA)
    assert ei.value.column == "tau1"
    assert "looks like a flexible_arm record" in str(ei.value)


def test_missing_channel():
    rec = arm_record()
    cols = {k: v for k, v in rec.columns.items() if k != "eps3"}
    with pytest.raises(MeasurementError) as ei:
        check_against_rig(Record(rec.t, cols), ARM)
    assert ei.value.column == "eps3" and "missing column 'eps3'" in str(ei.value)
    # a rig with two gauges does not need eps3
    check_against_rig(Record(rec.t, cols), with_values(ARM, {"gauges.positions": [0.05, 0.25]}))


@pytest.mark.parametrize("rate, ok", [(1000.0, True), (1005.0, True), (995.0, True), (500.0, False),
                                      (1020.0, False), (2000.0, False)])
def test_sample_rate_against_the_rig(rate, ok):
    rec = arm_record(rate=rate)
    if ok:
        check_against_rig(rec, ARM)
        return
    with pytest.raises(MeasurementError) as ei:
        check_against_rig(rec, ARM)
    assert ei.value.column == "t" and "sample rate" in str(ei.value) and "1000 Hz" in str(ei.value)
    check_against_rig(rec, with_values(ARM, {"sampling.rate": rate}))  # the right rig accepts it


@pytest.mark.parametrize("rig, column, bad, fine", [
    (ARM, "torque", 1.6 * 5.08, 1.4 * 5.08),
    (ARM, "eps2", 0.02, 5e-3),
    (ARM, "eps1", -0.02, -5e-3),
    (SCARA, "tau1", 460.0, 440.0),
    (SCARA, "tau2", -160.0, -140.0),
    (SCARA, "f3", 800.0, 700.0),
])
def test_values_far_outside_the_physical_range(rig, column, bad, fine):
    base = arm_record() if rig is ARM else scara_record()

    def with_value(v):
        col = base[column].copy()
        col[17] = v
        return base.with_columns(**{column: col})

    check_against_rig(with_value(fine), rig)
    with pytest.raises(MeasurementError) as ei:
        check_against_rig(with_value(bad), rig)
    assert ei.value.column == column and "physical range" in str(ei.value)
    assert "t = 0.017 s" in str(ei.value)
    check_against_rig(with_value(bad), rig, physical_limits=False)


# --------------------------------------------------------------------------- fuzz
NAME_CHARS = st.characters(codec="utf-8", exclude_characters=",", exclude_categories=("Cc", "Zl", "Zp", "Cs"))
NAMES = st.text(NAME_CHARS, min_size=1, max_size=8).map(str.strip).filter(lambda s: s and s != "t")
META_KEYS = st.text(st.characters(codec="utf-8", exclude_characters=":", exclude_categories=("Cc", "Zs", "Zl", "Zp", "Cs")),
                    min_size=1, max_size=8).map(str.strip).filter(lambda s: s and not any(c.isspace() for c in s))
META_VALUES = st.text(st.characters(codec="utf-8", exclude_categories=("Cc", "Zl", "Zp", "Cs")),
                      max_size=20).map(str.strip).filter(lambda s: s == " ".join(s.splitlines()))
FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
VALUES = st.floats(-1e308, 1e308)  # 1.7976931348623157e308 prints as 1.797693135e+308, which is inf


@st.composite
def records(draw):
    n = draw(st.integers(1, 30))
    rate = draw(st.floats(1.0, 5000.0))
    t0 = draw(st.floats(-2e9, 2e9))
    names = draw(st.lists(NAMES, max_size=5, unique=True))
    cols = {c: np.array(draw(st.lists(VALUES, min_size=n, max_size=n))) for c in names}
    meta = draw(st.dictionaries(META_KEYS, META_VALUES, max_size=4))
    return record_from_arrays(t0 + np.arange(n) / rate, cols, meta)


@given(records())
@settings(max_examples=150, deadline=None)
def test_any_record_round_trips(rec):
    text = rec.to_csv_text()
    back = parse_csv(text)
    assert back.n == rec.n and list(back.columns) == list(rec.columns)
    np.testing.assert_array_equal(back.t, printed(rec.t, "%.16g"))
    for c in rec.columns:
        np.testing.assert_array_equal(back[c], printed(rec[c], "%.10g"))
    assert back.meta == dict(rec.meta)
    assert back.to_csv_text() == text


def _invariants(rec: Record) -> None:
    assert rec.t.ndim == 1 and rec.n >= 1 and np.all(np.isfinite(rec.t))
    assert np.all(np.diff(rec.t) > 0)
    for v in rec.columns.values():
        assert v.shape == rec.t.shape and np.all(np.isfinite(v))


@given(st.text(max_size=300))
@settings(max_examples=300, deadline=None)
def test_random_text_is_a_record_or_a_measurement_error(text):
    try:
        rec = parse_csv(text)
    except MeasurementError as e:
        assert str(e) and (e.line is None or e.line >= 1)
        return
    _invariants(rec)


VALID = csv_with(rows=[f"{k / 1000:g},{0.1 * k},{k * 1e-3},0.5,1e-6,-2e-6,3.5e-7" for k in range(12)])
TOKENS = st.one_of(st.text(max_size=6), FINITE.map(repr), st.sampled_from(
    ["nan", "inf", "-inf", "1e400", "", " ", "#", "1,2", "0x1", "1e", "１", "1_0", "\t2"]))


@st.composite
def corrupted(draw):
    text = VALID
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["insert", "delete", "dup_line", "drop_line", "swap_lines"]))
        lines = text.split("\n")
        if op == "insert":
            i = draw(st.integers(0, len(text)))
            text = text[:i] + draw(TOKENS) + text[i:]
        elif op == "delete":
            i = draw(st.integers(0, len(text)))
            text = text[:i] + text[i + draw(st.integers(1, 8)):]
        else:
            i = draw(st.integers(0, len(lines) - 1))
            j = draw(st.integers(0, len(lines) - 1))
            if op == "dup_line":
                lines.insert(j, lines[i])
            elif op == "drop_line":
                del lines[i]
            else:
                lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
    return text


@given(corrupted())
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_corrupted_files_are_a_record_or_a_measurement_error(text):
    try:
        rec = parse_csv(text)
    except MeasurementError as e:
        assert str(e)
        if e.line is not None:
            assert 1 <= e.line <= len(text.splitlines())
        return
    _invariants(rec)


@given(st.integers(0, 11), st.integers(1, 6), TOKENS)
@settings(max_examples=300, deadline=None)
def test_one_bad_field_is_reported_where_it_is(row, col, token):
    """A field replaced by any token: parsed as float(token) if that is a finite number, else an
    error naming that line and that column (fast and slow parser paths agree)."""
    assume("," not in token and "\n" not in token and "\r" not in token and token == " ".join(token.splitlines()))
    lines = VALID.split("\n")
    header = lines[2].split(",")
    fields = lines[3 + row].split(",")
    fields[col] = token
    lines[3 + row] = ",".join(fields)
    text = "\n".join(lines)
    try:
        value = float(token)
    except ValueError:
        value = None
    if value is not None and math.isfinite(value):
        rec = parse_csv(text)
        assert rec[header[col]][row] == value
        return
    with pytest.raises(MeasurementError) as ei:
        parse_csv(text)
    assert (ei.value.line, ei.value.column) == (4 + row, header[col])


@given(st.integers(1, 10), FINITE | st.sampled_from([math.nan, math.inf]))
@settings(max_examples=150, deadline=None)
def test_a_bad_time_is_reported_at_its_line(row, value):
    rows = [f"{k / 1000:g},0,0,0,0,0,0" for k in range(12)]
    assume(not math.isclose(value, row / 1000, rel_tol=0, abs_tol=2e-5))
    rows[row] = f"{value!r},0,0,0,0,0,0"
    with pytest.raises(MeasurementError) as ei:
        parse_csv(csv_with(rows=rows))
    assert ei.value.column == "t"
    assert ei.value.line in (4 + row, 5 + row)


def test_arm_required_names_the_spec_columns():
    assert ARM_REQUIRED == ("t", "torque", "theta", "theta_dot", "eps1")
    assert SCARA_REQUIRED == ("t", "tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot",
                              "theta2_dot", "d3_dot")
