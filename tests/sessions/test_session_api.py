"""The REST router on a small FastAPI app with stand-in token dependencies, on both backends.

Includes the import fuzz: malformed rig and measurement files (hypothesis)
never give a 5xx and never leave a half-made session.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.io
import sqlalchemy as sa
from fastapi import Depends, FastAPI, Header, HTTPException
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drivers import telemetry
from plant.measurement import parse_csv
from plant.rig import builtin_rig_path, dumps_rig
from plant.simulate import simulate
from sessions.api import make_router
from sessions.tables import CHUNKS, EVENTS, SESSIONS
from sessiondata import ARM, live_meta, ticks, write_session

C = telemetry.index("flexible_arm")   # column indices of a tick row, from the channel table

OP, VIEW = "operator-token-1", "viewer-token-2"
AS_OP = {"Authorization": f"Bearer {OP}"}
AS_VIEW = {"Authorization": f"Bearer {VIEW}"}
RIG_TOML = builtin_rig_path("flexarm-default").read_bytes()


def require_viewer(authorization: str | None = Header(None)) -> str:
    token = (authorization or "").removeprefix("Bearer ")
    if token not in (OP, VIEW):
        raise HTTPException(401, "missing or invalid token")
    return "operator" if token == OP else "viewer"


def require_operator(role: str = Depends(require_viewer)) -> str:
    if role != "operator":
        raise HTTPException(403, "needs the operator token")
    return role


@pytest.fixture
def client(store):
    app = FastAPI()
    app.include_router(make_router(store, require_viewer, require_operator, max_upload_bytes=2 * 2**20,
                                   software_version="test"))
    with TestClient(app) as c:
        yield c


def measurement_csv(n: int = 200, **changes) -> bytes:
    rec = simulate(ARM, np.full(n, 0.2), n / 1000.0, seed=3)
    return rec.to_csv_text().encode()


def post_import(client, csv: bytes, rig: bytes | None = RIG_TOML, headers=AS_OP, **form):
    files = {"measurement": ("run.csv", csv, "text/csv")}
    if rig is not None:
        files["rig"] = ("rig.toml", rig, "application/toml")
    return client.post("/api/sessions/import", files=files, data=form, headers=headers)


def counts(store) -> tuple[int, int, int]:
    with store.engine.connect() as c:
        return tuple(c.execute(sa.select(sa.func.count()).select_from(t)).scalar() for t in (SESSIONS, CHUNKS, EVENTS))


# --------------------------------------------------------------------------- reading
def test_list_paginates_and_filters(client, store):
    ids = [store.create_session(live_meta(started_at=f"2026-04-0{d}T00:00:00Z")) for d in (1, 2, 3)]
    r = client.get("/api/sessions", params={"limit": 2}, headers=AS_VIEW)
    assert r.status_code == 200
    body = r.json()
    assert body["total"] == 3 and [s["id"] for s in body["items"]] == [ids[2], ids[1]] and body["limit"] == 2
    assert [s["id"] for s in client.get("/api/sessions", params={"offset": 2}, headers=AS_VIEW).json()["items"]] \
        == [ids[0]]
    r = client.get("/api/sessions", params={"since": "2026-04-02T00:00:00Z", "kind": "live",
                                            "rig": "flexarm-default"}, headers=AS_VIEW)
    assert r.json()["total"] == 2
    for bad in ({"limit": 0}, {"limit": 501}, {"since": "yesterday"}, {"kind": "bogus"}, {"offset": -1}):
        assert client.get("/api/sessions", params=bad, headers=AS_VIEW).status_code == 422, bad
    assert client.get("/api/sessions").status_code == 401


def test_get_one_with_events_and_404(client, store):
    sid = write_session(store, ticks("flexible_arm", 0.3))
    store.add_event(sid, 0.1, "setpoint", {"theta": 1.0})
    r = client.get(f"/api/sessions/{sid}", headers=AS_VIEW)
    assert r.status_code == 200
    s = r.json()
    assert s["id"] == sid and s["n_samples"] == 300 and s["events"] == [{"t": 0.1, "kind": "setpoint",
                                                                          "payload": {"theta": 1.0}}]
    assert client.get("/api/sessions/" + "0" * 32, headers=AS_VIEW).status_code == 404


def test_samples_are_decimated_json_columns(client, store):
    X = ticks("flexible_arm", 1.0)
    sid = write_session(store, X)
    r = client.get(f"/api/sessions/{sid}/samples", params={"channels": "t,theta", "max_points": 100},
                   headers=AS_VIEW)
    assert r.status_code == 200
    body = r.json()
    assert body["step"] == 10 and body["n"] == 1000 and list(body["columns"]) == ["t", "theta"]
    assert body["columns"]["theta"] == X[::10, C["theta"]].tolist()
    r = client.get(f"/api/sessions/{sid}/samples", params={"t0": X[500, C["t"]], "t1": X[599, C["t"]], "max_points": 1000},
                   headers=AS_VIEW)
    assert r.json()["n"] == 100 and r.json()["columns"]["cycle"] == list(range(500, 600))
    assert r.json()["columns"]["q1_hat"] == [None] * 100      # NaN (no estimator) is JSON null, as a response model gives
    assert client.get(f"/api/sessions/{sid}/samples", params={"channels": "nope"}, headers=AS_VIEW).status_code == 422


def test_downloads_stream_every_format(client, store):
    X = ticks("flexible_arm", 1.0)
    sid = write_session(store, X)
    r = client.get(f"/api/sessions/{sid}/download", params={"format": "csv"}, headers=AS_VIEW)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert r.headers["content-disposition"].startswith('attachment; filename="flexarm-default-')
    assert parse_csv(r.text).n == 1000
    r = client.get(f"/api/sessions/{sid}/download", params={"format": "parquet"}, headers=AS_VIEW)
    assert pq.read_table(io.BytesIO(r.content))["theta"].to_numpy().tolist() == X[:, C["theta"]].tolist()
    r = client.get(f"/api/sessions/{sid}/download", params={"format": "mat"}, headers=AS_VIEW)
    assert scipy.io.loadmat(io.BytesIO(r.content))["theta"][:, 0].tolist() == X[:, C["theta"]].tolist()
    r = client.get(f"/api/sessions/{sid}/download", params={"format": "toml"}, headers=AS_VIEW)
    assert r.text == dumps_rig(ARM)
    assert client.get(f"/api/sessions/{sid}/download", params={"format": "xlsx"}, headers=AS_VIEW).status_code == 422
    assert client.get(f"/api/sessions/{'0' * 32}/download", headers=AS_VIEW).status_code == 404
    assert client.get(f"/api/sessions/{sid}/download").status_code == 401


# --------------------------------------------------------------------------- import
def test_import_creates_an_imported_session(client, store):
    csv = measurement_csv(300)
    r = post_import(client, csv)
    assert r.status_code == 201, r.text
    s = r.json()["session"]
    assert s["kind"] == "imported" and s["n_samples"] == 300 and s["user"] == "operator"
    assert s["software_version"] == "test" and s["meta"]["source"] == "run.csv"
    names, data = store.read_samples(r.json()["id"])
    rec = parse_csv(csv.decode())
    assert names == ["t", *rec.columns] and np.array_equal(data[:, 2], rec["theta"])
    r = post_import(client, csv, rig=None, rig_name="flexarm-default")
    assert r.status_code == 201


def error_of(r) -> dict:
    assert r.status_code == 422, r.text
    (d,) = r.json()["detail"]
    return d


def edit_line(csv: bytes, lineno: int, col: str, value: str) -> bytes:
    lines = csv.decode().splitlines()
    header = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    j = lines[header].split(",").index(col)
    cells = lines[lineno - 1].split(",")
    cells[j] = value
    lines[lineno - 1] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode()


def header_line(csv: bytes) -> int:
    return next(i for i, ln in enumerate(csv.decode().splitlines()) if not ln.startswith("#")) + 1


@pytest.mark.parametrize("case", ["not increasing", "nan", "missing column", "out of range", "not a number"])
def test_import_errors_name_line_and_column(client, store, case):
    csv = measurement_csv(100)
    h = header_line(csv)
    before = counts(store)
    if case == "not increasing":
        bad, line, col = edit_line(csv, h + 41, "t", "0.001"), h + 41, "t"
    elif case == "nan":
        bad, line, col = edit_line(csv, h + 12, "theta", "nan"), h + 12, "theta"
    elif case == "not a number":
        bad, line, col = edit_line(csv, h + 7, "eps2", "1.2.3"), h + 7, "eps2"
    elif case == "out of range":
        bad, line, col = edit_line(csv, h + 30, "torque", "500"), h + 30, "torque"
    else:
        lines = csv.decode().splitlines()
        idx = lines[h - 1].split(",").index("eps1")
        bad = "\n".join(",".join(c for k, c in enumerate(ln.split(",")) if k != idx) if i >= h - 1 else ln
                        for i, ln in enumerate(lines)).encode()
        line, col = h, "eps1"
    d = error_of(post_import(client, bad))
    assert d["type"] == "measurement_error" and d["loc"] == ["body", "measurement"]
    assert (d["line"], d["column"]) == (line, col), d
    assert f"line {line}" in d["msg"] and repr(col) in d["msg"]
    assert counts(store) == before


def test_import_refuses_bad_rig_files_and_wrong_kinds(client, store):
    before = counts(store)
    d = error_of(post_import(client, measurement_csv(), rig=b"[rig]\nname = 'x'\nkind = 'boat'\n"))
    assert d["type"] == "rig_error" and d["key"] == "rig.kind" and d["loc"] == ["body", "rig"]
    d = error_of(post_import(client, measurement_csv(), rig=RIG_TOML.replace(b"length = 0.9", b"length = -0.9")))
    assert d["key"] == "arm.length"
    d = error_of(post_import(client, measurement_csv(), rig=b"\xff\xfe[rig"))
    assert "UTF-8" in d["msg"]
    d = error_of(post_import(client, measurement_csv(), rig=builtin_rig_path("chula2-default").read_bytes()))
    assert d["column"] == "tau1" and "flexible_arm record" in d["msg"]
    d = error_of(post_import(client, measurement_csv(), rig=None))
    assert d["loc"] == ["body", "rig"]
    d = error_of(post_import(client, measurement_csv(), rig=None, rig_name="nope"))
    assert "built-in" in d["msg"]
    assert counts(store) == before


def test_import_needs_the_operator_and_a_sane_size(client, store):
    assert post_import(client, measurement_csv(), headers=AS_VIEW).status_code == 403
    assert post_import(client, measurement_csv(), headers={}).status_code == 401
    assert post_import(client, b"#" * (3 * 2**20)).status_code == 413
    assert counts(store)[0] == 0


def test_a_store_failure_midway_leaves_no_half_session(client, store, monkeypatch):
    import sessions.importer as imp

    calls = {"n": 0}
    real = imp.encode_block

    def failing(seq, block, *a):
        calls["n"] += 1
        if calls["n"] == 3:
            raise sa.exc.OperationalError("INSERT", {}, Exception("disk I/O error"))
        return real(seq, block, *a)

    monkeypatch.setattr(imp, "encode_block", failing)
    r = post_import(client, measurement_csv(3500))     # 4 chunks: the third fails after two were written
    assert r.status_code == 503 and "nothing was imported" in r.json()["detail"]
    assert calls["n"] == 3 and counts(store) == (0, 0, 0)


# --------------------------------------------------------------------------- fuzz
VALID = measurement_csv(60)
TOKENS = ["nan", "inf", "-inf", "", " ", "1e999", "abc", "0x10", "1,2", "\"3\"", "1e-400", "++1", "٣", "\x00",
          "# x", "t", "1e308", "-0", "9" * 400]


@st.composite
def broken_csv(draw) -> bytes:
    lines = VALID.decode().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["cell", "drop", "dup", "swap", "insert", "truncate", "header", "bytes"]))
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if op == "cell" and lines:
            cells = lines[i].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(st.sampled_from(TOKENS) | st.text(max_size=8))
            lines[i] = ",".join(cells)
        elif op == "drop" and lines:
            del lines[i]
        elif op == "dup" and lines:
            lines.insert(i, lines[i])
        elif op == "swap" and len(lines) > 1:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "insert":
            lines.insert(i, draw(st.text(max_size=40)))
        elif op == "truncate":
            lines = lines[:i]
        elif op == "header" and lines:
            h = next((k for k, ln in enumerate(lines) if not ln.startswith("#")), 0)
            lines[h] = draw(st.sampled_from(["t,torque", "t,t,theta", "", "theta,t", lines[h] + ",", "t;torque"]))
    data = ("\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))).encode()
    if draw(st.booleans()) and data:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + draw(st.binary(max_size=6)) + data[k:]
    return data


@st.composite
def broken_rig(draw) -> bytes:
    text = RIG_TOML
    if draw(st.booleans()):
        return text
    k = draw(st.integers(0, len(text)))
    return text[:k] + draw(st.binary(max_size=12)) + text[k + draw(st.integers(0, 20)):]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(csv=broken_csv(), rig=broken_rig())
def test_fuzzed_imports_never_5xx_nor_half_made(client, store, csv, rig):
    before = counts(store)
    r = post_import(client, csv, rig=rig)
    assert r.status_code in (201, 413, 422), r.text
    event(f"{r.status_code} {r.json()['detail'][0]['type'] if r.status_code == 422 else ''}")
    after = counts(store)
    if r.status_code == 201:
        sid = r.json()["id"]
        s = store.get_session(sid)
        assert after[0] == before[0] + 1 and s["end_reason"] == "imported"
        assert store.verify(sid)["samples"] == s["n_samples"] == parse_csv(csv.decode("utf-8")).n
    else:
        assert after == before
        d = r.json()["detail"]
        assert isinstance(d, str) or d[0]["type"] in ("measurement_error", "rig_error"), d


# --------------------------------------------------------------------------- delete
def test_delete_is_for_the_operator_and_not_while_recording(client, store):
    done = write_session(store, ticks("flexible_arm", 0.1))
    recording = store.create_session(live_meta())
    assert client.delete(f"/api/sessions/{done}", headers=AS_VIEW).status_code == 403
    assert client.delete(f"/api/sessions/{done}").status_code == 401
    r = client.delete(f"/api/sessions/{recording}", headers=AS_OP)
    assert r.status_code == 409 and "still recording" in r.json()["detail"]
    assert client.delete(f"/api/sessions/{done}", headers=AS_OP).status_code == 204
    assert client.get(f"/api/sessions/{done}", headers=AS_VIEW).status_code == 404
    assert client.delete(f"/api/sessions/{done}", headers=AS_OP).status_code == 404
    assert json.loads(client.get("/api/sessions", headers=AS_VIEW).text)["total"] == 1


def test_the_store_may_be_given_late(store):
    """As ``create_app`` does: the router is built before the lifespan opens the store."""
    holder = {"store": None}
    app = FastAPI()
    app.include_router(make_router(lambda: holder["store"], require_viewer, require_operator))
    with TestClient(app) as c:
        r = c.get("/api/sessions", headers=AS_VIEW)
        assert r.status_code == 503 and "not open" in r.json()["detail"]
        holder["store"] = store
        sid = write_session(store, ticks("flexible_arm", 0.1))
        assert c.get("/api/sessions", headers=AS_VIEW).json()["items"][0]["id"] == sid
        assert c.get(f"/api/sessions/{sid}/download", params={"format": "csv"}, headers=AS_VIEW).status_code == 200
        assert post_import(c, measurement_csv()).status_code == 201
