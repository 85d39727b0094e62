"""Bad input is a 422 naming field, value and rule, and never disturbs a running loop."""

from __future__ import annotations


import pytest

from srvhelp import OP, VI, start, stop_all, tweaked_gains, wait_until


@pytest.fixture(scope="module")
def eid(client):
    e = start(client)
    yield e
    stop_all(client)


def detail(r):
    assert r.status_code == 422, r.text
    d = r.json()["detail"]
    assert isinstance(d, list) and d
    return d[0]


@pytest.mark.parametrize("body,field,needle", [
    ({"rig": "nope", "driver": "sim", "controller": "pd"}, "rig", "unknown rig"),
    ({"rig": "flexarm-default", "driver": "nope", "controller": "pd"}, "driver", "installed"),
    ({"rig": "flexarm-default", "driver": "sim", "controller": "nope"}, "controller", "known"),
    ({"rig": "flexarm-default", "driver": "sim", "controller": "pd", "driver_options": {"speed": 3}},
     "speed", "Extra inputs"),
    ({"rig": "flexarm-default", "driver": "sim", "controller": "pd",
      "driver_options": {"effects": ["hub_coulomb_friction:torque=99"]}}, "torque", "99"),
    ({"rig": "flexarm-default", "driver": "canopen", "controller": "pd", "driver_options": {"interface": "x"}},
     "interface", "python-can"),
    ({"rig": "flexarm-default", "controller": "pd", "unknown": 1}, "unknown", "Extra inputs"),
])
def test_bad_experiment_requests(client, eid, body, field, needle):
    d = detail(client.post("/api/experiments", json=body, headers=OP))
    text = f"{d['loc']} {d['msg']} {d.get('input')}"
    assert field in text and needle in text


@pytest.mark.parametrize("body,field,value,rule", [
    ({"theta": 9.0}, "theta", 9.0, "limits"),
    ({"theta": 0.1, "duration": -1}, "duration", -1, "greater than or equal"),
    ({"theta1": 0.1}, "theta1", 0.1, "flexible-arm setpoint"),
    ({"x": 0.1, "y": 0.1, "z": 0.1}, "x", 0.1, "flexible-arm setpoint"),
    ({}, "theta", None, "flexible-arm setpoint"),
    ({"theta": "fast"}, "theta", "fast", "valid number"),
])
def test_bad_setpoints(client, eid, body, field, value, rule):
    d = detail(client.put(f"/api/experiments/{eid}/setpoint", json=body, headers=OP))
    assert field in d["loc"] and d["input"] == value and rule in d["msg"]


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_setpoint(client, eid, literal):
    r = client.put(f"/api/experiments/{eid}/setpoint", content='{"theta": %s}' % literal,
                   headers={**OP, "content-type": "application/json"})
    d = detail(r)
    assert "theta" in d["loc"] and "finite" in d["msg"]


def test_bad_gains(client, eid):
    gains = client.get(f"/api/experiments/{eid}/gains", headers=VI).json()["gains"]
    _, key = tweaked_gains(gains)
    wrong_shape = {key: [[1.0, 2.0, 3.0]] * 7}
    d = detail(client.put(f"/api/experiments/{eid}/gains", json={"gains": wrong_shape}, headers=OP))
    assert key in d["msg"]
    d = detail(client.put(f"/api/experiments/{eid}/gains", content='{"gains": {"%s": [NaN]}}' % key,
                          headers={**OP, "content-type": "application/json"}))
    assert "NaN" in d["msg"] or "finite" in d["msg"]
    d = detail(client.put(f"/api/experiments/{eid}/gains", json={"gains": {key: 1.0}, "weights": {"Q": [1]}},
                          headers=OP))
    assert "exactly one" in d["msg"]
    d = detail(client.put(f"/api/experiments/{eid}/gains", json={"gains": {key: "high"}}, headers=OP))
    assert key in d["msg"]


def test_a_rate_gain_past_the_sampling_bound_is_refused_in_words(client, eid):
    """kd = 6 N m s/rad: stable on the 2-mode design model, unstable on the real beam (2·J_eff/h = 5.1)."""
    d = detail(client.put(f"/api/experiments/{eid}/gains", json={"gains": {"kd": 6.0}}, headers=OP))
    assert "gains" in d["loc"] and "2·J_eff/h" in d["msg"] and "force=true" in d["msg"], d


def test_unknown_experiment_is_404(client):
    assert client.put("/api/experiments/nope/setpoint", json={"theta": 0.1}, headers=OP).status_code == 404
    assert client.get("/api/experiments/nope", headers=VI).status_code == 404


def test_none_of_it_disturbed_the_loop(client, eid):
    """After every refused request above, the experiment still runs with no command applied."""
    def status():
        return next(e for e in client.get("/api/status", headers=VI).json()["experiments"] if e["id"] == eid)
    before = status()
    # the loop still counts cycles: wait for its next published count (no sleep that a loaded machine outlasts)
    wait_until(lambda: status()["loop"]["cycles"] > before["loop"]["cycles"], what="the loop's cycle count to advance")
    exp = client.get(f"/api/experiments/{eid}", headers=VI).json()
    assert exp["state"] == "running" and exp["events"] == [] and exp["setpoint"] is None
