"""Downloads on both backends: the spec CSV, Parquet and .mat hold the stored numbers; round trips."""

from __future__ import annotations

import io
import json
import tracemalloc

import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.io

from drivers import telemetry
from plant.errors import MeasurementError
from plant.measurement import check_against_rig, parse_csv
from plant.rig import loads_rig
from sessions import export, importer
from sessions.recorder import Recorder
from sessiondata import ARM, SCARA, live_meta, ticks, write_session

NAMES = telemetry.names("flexible_arm")
C = telemetry.index("flexible_arm")
# the spec's columns first and exact, then t_loop, then the other channels in channel-table order
ARM_CSV = ["t", "torque", "theta", "theta_dot", "eps1", "eps2", "eps3", "q1", "q2", "t_loop", "cycle", "period",
           "lateness", "data_age", "setpoint", "theta_hat"]
NAN_COLUMNS = ["q1_hat", "q2_hat", "theta_dot_hat", "q1_dot_hat", "q2_dot_hat"]


def download(store, sid, fmt) -> bytes:
    return b"".join(export.export(store, sid, fmt)[0])


def recorded(store, X, events=()) -> str:
    """A session recorded through the Recorder, as the server does."""
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES, max_queue_chunks=1000).start()
    for t, kind, payload in events:
        rec.event(t, kind, payload)
    for i in range(0, len(X), 20):
        rec.append(X[i:i + 20])
    rec.close("stopped")
    return sid


def test_csv_is_the_spec_measurement_format(store):
    X = ticks("flexible_arm", 2.0)
    sid = recorded(store, X, [(0.5, "setpoint", {"theta": 0.3})])
    chunks, media, name = export.export(store, sid, "csv")
    assert media.startswith("text/csv") and name.endswith(".csv") and name.startswith("flexarm-default-20260102")
    text = b"".join(chunks).decode()
    rec = parse_csv(text)
    check_against_rig(rec, ARM)                  # a valid measurement of the rig: uniform t, rate, columns
    assert store.get_session(sid)["nonfinite"] == NAN_COLUMNS
    assert ["t", *rec.columns] == ARM_CSV
    assert rec.meta["session"] == sid and rec.meta["rig"] == "flexarm-default" and rec.meta["end_reason"] == "stopped"
    assert json.loads(rec.meta["gains"]) == {"K": [1.0, 2.0, 3.0]}
    assert json.loads(rec.meta["events"]) == [{"t": 0.5, "kind": "setpoint", "payload": {"theta": 0.3}}]
    assert json.loads(rec.meta["units"])["theta"] == "rad"
    assert rec.meta["omitted_columns"].startswith(", ".join(NAN_COLUMNS))
    # t is the scheduled time t_loop − lateness (16 digits), everything else the stored value (10 digits)
    np.testing.assert_allclose(rec.t, X[:, C["t"]] - X[:, C["lateness"]], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(rec["t_loop"], X[:, C["t"]], rtol=5e-10, atol=0)
    for c in ARM_CSV[1:]:
        if c != "t_loop":
            np.testing.assert_allclose(rec[c], X[:, C[c]], rtol=5e-10, atol=1e-300, err_msg=c)


def test_scara_csv_puts_the_spec_columns_first(store):
    X = ticks("scara", 0.5)
    sid = write_session(store, X, rig=SCARA)
    rec = parse_csv(download(store, sid, "csv").decode())
    check_against_rig(rec, SCARA)
    assert list(rec.columns)[:10] == ["tau1", "tau2", "f3", "theta1", "theta2", "d3", "theta1_dot", "theta2_dot",
                                      "d3_dot", "t_loop"]


def test_record_download_import_gives_identical_samples(store):
    X = ticks("flexible_arm", 3.0)
    sid = recorded(store, X, [(1.0, "setpoint", {"theta": 0.3}), (2.0, "gains", {"K": [4.0, 5.0]})])
    csv1 = download(store, sid, "csv")
    toml = download(store, sid, "toml")
    new = importer.import_measurement(store, toml, csv1, user="student", csv_source="run.csv")
    s = store.get_session(new)
    assert s["kind"] == "imported" and s["end_reason"] == "imported" and s["user"] == "student"
    assert s["rig"] == "flexarm-default" and s["rig_digest"] == store.get_session(sid)["rig_digest"]
    assert s["n_samples"] == len(X) and s["meta"]["source"] == "run.csv"
    assert store.events(new) == store.events(sid)
    names, Y = store.read_samples(new)
    assert names == ARM_CSV
    printed = parse_csv(csv1.decode())
    for j, c in enumerate(names):                # identical to the CSV's printed precision: exactly its numbers
        assert np.array_equal(Y[:, j], printed[c]), c
    for c in ARM_CSV[1:]:
        src = X[:, C["t"]] if c == "t_loop" else X[:, C[c]]
        np.testing.assert_allclose(Y[:, names.index(c)], src, rtol=5e-10, atol=1e-300, err_msg=c)
    # and the imported session downloads to the same rows again (nothing drifts on a second trip)
    csv2 = download(store, new, "csv")
    body = [ln for ln in csv1.decode().splitlines() if not ln.startswith("#")]
    assert [ln for ln in csv2.decode().splitlines() if not ln.startswith("#")] == body


def test_parquet_holds_the_same_numbers(store):
    X = ticks("flexible_arm", 2.0)
    sid = recorded(store, X, [(0.5, "setpoint", {"theta": 0.3})])
    table = pq.read_table(io.BytesIO(download(store, sid, "parquet")))
    assert table.column_names == ARM_CSV + NAN_COLUMNS
    assert table.num_rows == len(X)
    for c in table.column_names:
        got = table[c].to_numpy()
        want = {"t": X[:, C["t"]] - X[:, C["lateness"]], "t_loop": X[:, C["t"]]}.get(c)
        assert np.array_equal(got, X[:, C[c]] if want is None else want, equal_nan=True), c
    meta = table.schema.metadata
    assert json.loads(meta[b"armlab.session"])["id"] == sid
    assert json.loads(meta[b"armlab.events"])[0]["kind"] == "setpoint"
    assert loads_rig(meta[b"armlab.rig_toml"].decode()) == ARM
    csv = parse_csv(download(store, sid, "csv").decode())
    for c in csv.columns:                        # the CSV is these numbers, rounded for print
        np.testing.assert_allclose(csv[c], table[c].to_numpy(), rtol=5e-10, atol=1e-300)


def test_mat_opens_in_scipy_and_holds_the_same_numbers(store):
    X = ticks("flexible_arm", 2.0)
    sid = recorded(store, X, [(0.5, "setpoint", {"theta": 0.3})])
    data = download(store, sid, "mat")
    m = scipy.io.loadmat(io.BytesIO(data))
    channels = [str(c[0]) for c in m["channels"][0]]
    assert channels == ARM_CSV + NAN_COLUMNS
    for c in channels:
        assert m[c].shape == (len(X), 1) and m[c].dtype == np.float64
        want = {"t": X[:, C["t"]] - X[:, C["lateness"]], "t_loop": X[:, C["t"]]}.get(c)
        assert np.array_equal(m[c][:, 0], X[:, C[c]] if want is None else want, equal_nan=True), c
    assert json.loads(str(m["meta_json"][0]))["id"] == sid
    assert json.loads(str(m["events_json"][0]))[0]["payload"] == {"theta": 0.3}
    assert loads_rig(str(m["rig_toml"][0])) == ARM
    # MATLAB (and Octave) read the same layout: whos sees one n×1 double per channel
    whos = dict((n, (shape, cls)) for n, shape, cls in scipy.io.whosmat(io.BytesIO(data)))
    assert whos["theta"] == ((len(X), 1), "double") and whos["channels"] == ((1, len(channels)), "cell")


def test_toml_is_the_rig_as_run(store):
    sid = write_session(store, ticks("flexible_arm", 0.1))
    chunks, media, name = export.export(store, sid, "toml")
    assert media.startswith("application/toml") and name.endswith(".toml")
    assert loads_rig(b"".join(chunks).decode()) == ARM


def test_empty_session_downloads(store):
    sid = store.create_session(live_meta())
    store.set_channels(sid, NAMES, 1000.0)
    store.close_session(sid, "error")
    assert download(store, sid, "csv").decode().splitlines()[-1].startswith("t,torque,theta")
    assert pq.read_table(io.BytesIO(download(store, sid, "parquet"))).num_rows == 0
    assert scipy.io.loadmat(io.BytesIO(download(store, sid, "mat")))["theta"].shape == (0, 1)


def test_a_gap_is_named_in_the_csv_and_stops_an_import_at_its_line(store):
    X = ticks("flexible_arm", 1.0)
    sid = store.create_session(live_meta())
    rec = Recorder(store, sid, NAMES, max_queue_chunks=1000).start()   # no overflow: one gap only
    rec.append(X[:400])
    rec.append(X[450:])                          # 50 ticks never arrived
    rec.close("stopped")
    text = download(store, sid, "csv").decode()
    assert json.loads(next(ln for ln in text.splitlines() if ln.startswith("# gaps:"))[len("# gaps: "):])[0][
        "samples_lost"] == 50
    header = next(i for i, ln in enumerate(text.splitlines()) if not ln.startswith("#"))
    with pytest.raises(MeasurementError, match="non-uniform time") as err:
        importer.import_measurement(store, download(store, sid, "toml"), text)
    assert err.value.line == header + 1 + 401 and err.value.column == "t"


def test_unknown_format_and_missing_rig_file(store):
    sid = store.create_session({"kind": "live", "rig": "x"})
    with pytest.raises(export.ExportError, match="format"):
        export.export(store, sid, "xlsx")
    with pytest.raises(export.ExportError, match="no rig file"):
        export.export(store, sid, "toml")


def test_round_significant_matches_printf():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.standard_normal(3000) * 10.0 ** rng.integers(-12, 12, 3000), [0.0, -0.0, 1e300]])
    r = export.round_significant(x, 10)
    assert [float(f"{v:.10g}") for v in x] == r.tolist()
    assert max(len(repr(float(v)).lstrip("-").replace(".", "").split("e")[0].strip("0")) for v in r) <= 10


def test_download_memory_does_not_grow_with_length(store, monkeypatch):
    # small blocks, so both sessions span many: what is measured is whether
    # anything accumulates, not the block size (bench/sessions.py measures that)
    for k in ("CSV_BLOCK_ROWS", "PARQUET_ROW_GROUP", "MAT_BLOCK_ROWS"):
        monkeypatch.setattr(export, k, 1024)
    short, long_ = _tiled(store, 20_000), _tiled(store, 100_000)   # 20 s and 100 s at 1 kHz

    def peak(sid, fmt):
        tracemalloc.start()
        size = sum(len(b) for b in export.export(store, sid, fmt)[0])
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top, size

    for fmt in ("csv", "parquet", "mat"):
        (p_short, n_short), (p_long, n_long) = peak(short, fmt), peak(long_, fmt)
        assert n_long > 4 * n_short
        assert p_long < 1.3 * p_short + 2**20, (fmt, p_short, p_long)   # 5x the samples, not 5x the memory


def _tiled(store, n):
    base = ticks("flexible_arm", 2.0)
    X = np.resize(base, (n, base.shape[1]))
    X[:, C["cycle"]] = np.arange(n)
    X[:, C["t"]] = np.arange(n) * 1e-3 + X[:, C["lateness"]]
    return write_session(store, X, chunk_rows=125)   # both span several pages of chunks


def test_a_database_from_before_a_new_column_is_upgraded_and_still_downloads(backend):
    from sessions.store import SessionStore

    st = SessionStore.from_url(*backend)
    X = ticks("flexible_arm", 0.5)
    sid = write_session(st, X)
    with st.engine.begin() as c:                 # what an older armlab left: no column, so no list,
        c.exec_driver_sql("ALTER TABLE sessions DROP COLUMN nonfinite")
        c.exec_driver_sql("DROP TABLE alembic_version")   # and no Alembic revision either
    st.close()
    st = SessionStore.from_url(*backend)         # migrations add the column back, NULL for the old row
    try:
        assert st.get_session(sid)["nonfinite"] is None
        rec = parse_csv(download(st, sid, "csv").decode())
        assert ["t", *rec.columns] == ARM_CSV and rec.meta["omitted_columns"].startswith(", ".join(NAN_COLUMNS))
        assert st.get_session(write_session(st, X))["nonfinite"] == NAN_COLUMNS
    finally:
        st.close()
