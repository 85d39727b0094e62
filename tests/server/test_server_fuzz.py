"""Schemathesis fuzzes every operation of the OpenAPI schema: no input makes a 5xx.

Cases are generated from the app's own schema and sent through the test
client (so the lifespan and the loop processes run); half of the cases that
take an experiment id get the id of a running experiment, so setpoint and
gains fuzzing reach the validation code, not only the 404.
"""

from __future__ import annotations

import random
import tempfile
from pathlib import Path

import pytest

from srvhelp import OP, VI, controllers, make_settings, need, stop_all

schemathesis = need("schemathesis", "schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402

from server.app import create_app  # noqa: E402

# the schema of an app built like the shared test app (no lifespan needed to read it)
SCHEMA = schemathesis.openapi.from_dict(
    create_app(make_settings(Path(tempfile.gettempdir()) / "armlab-fuzz-unused"), controllers=controllers()).openapi())
_rng = random.Random(0)


@pytest.fixture(scope="module")
def live(client):
    yield client
    stop_all(client)


def running_experiment(c) -> str:
    c.post("/api/estop/reset", headers=OP)
    for e in c.get("/api/experiments", headers=OP).json():
        if e["state"] == "running" and e["rig"] == "flexarm-default":
            return e["id"]
    r = c.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "pd"}, headers=OP)
    assert r.status_code in (201, 503), r.text   # 503: the loop process did not start in time (a loaded machine)
    return r.json()["id"] if r.status_code == 201 else "not-started"


@SCHEMA.parametrize()
@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.filter_too_much])
def test_no_server_errors(case, live):
    headers = dict(case.headers or {})
    headers.update(_rng.choice([OP, OP, VI, {}]))
    if case.path_parameters and "experiment_id" in case.path_parameters and _rng.random() < 0.5:
        case.path_parameters["experiment_id"] = running_experiment(live)
    kw = case.as_transport_kwargs(base_url="http://testserver")
    body = {}
    if "json" in kw:
        body["json"] = kw["json"]
    elif kw.get("data") is not None:
        body["content"] = kw["data"] if isinstance(kw["data"], (bytes, str)) else str(kw["data"])
    r = live.request(kw["method"], kw["url"], params=kw.get("params"), headers={**kw.get("headers", {}), **headers},
                     **body)
    assert r.status_code < 500, f"{case.method} {case.formatted_path}: {r.status_code} {r.text[:300]}"
    if case.method.upper() != case.operation.method.upper():   # schemathesis probes other methods: routing's 405
        assert r.status_code in (404, 405), f"{case.method} {case.path}: {r.status_code}"
        return
    documented = set(case.operation.definition.raw.get("responses", {}))
    assert str(r.status_code) in documented or "default" in documented, \
        f"{case.method} {case.path}: {r.status_code} is not in its OpenAPI responses {sorted(documented)}: {r.text[:200]}"
    if r.status_code == 422:
        assert r.json()["detail"], "a 422 says what is wrong"
