"""The 3D view without a browser: the drawing adapters against the plant models, and the
viser scene (a real viser server on loopback) driven by a fake live feed and a fake session
store: poses, the noise threshold, exaggeration, follow and its owner, the model ghost,
another arm rig, and the port moving on when busy."""

from __future__ import annotations

import dataclasses
import math
import socket

import numpy as np
import pytest

from drivers import telemetry
from plant.rig import load_rig

ARM, SCARA = load_rig("flexarm-default"), load_rig("chula2-default")


def hub_yaw(wxyz) -> float:
    return 2 * math.atan2(wxyz[3], wxyz[0])


def test_arm_drawing_is_the_mode_shape_deflection():
    from plant.flexarm.model import arm_model
    from server.view3d import ArmDrawing

    d = ArmDrawing(ARM)
    q = np.array([0.004, -0.001])
    p1, p5 = d.pose(0.3, q, 1.0), d.pose(0.3, q, 5.0)
    u_tip = float(arm_model(ARM).modes.shape(ARM.arm.length)[:, 0] @ q)
    assert p1["tip_deflection"] == pytest.approx(u_tip, rel=1e-9)
    assert p1["tip"][1] == pytest.approx(u_tip) and p5["tip"][1] == pytest.approx(5 * u_tip)
    assert [g[0] for g in p1["gauges"]] == pytest.approx(list(ARM.gauges.positions))
    assert p1["vertices"].shape == (4 * 41, 3) and p1["vertices"][:, 0].max() == pytest.approx(0.9, abs=0.005)
    assert hub_yaw(p1["hub"]) == pytest.approx(0.3)


def test_scara_drawing_composes_to_the_forward_kinematics():
    from plant.scara.kinematics import forward
    from server.view3d import ScaraDrawing
    from server.view3d.drawing import _rz

    d = ScaraDrawing(SCARA)
    for q in ([0.0, 0.0, 0.1], [0.6, -0.4, 0.2], [-2.0, 1.5, 0.45]):
        p = d.pose(np.array(q))
        t1, t2 = hub_yaw(p["link1"]), hub_yaw(p["link2"])
        quill = _rz(t1) @ (p["link2_position"] + _rz(t2) @ p["quill_position"])
        tool = forward(SCARA, q)
        assert quill[:2] == pytest.approx(tool[:2], abs=1e-12)
        assert quill[2] - SCARA.link3.stroke / 2 == pytest.approx(tool[2], abs=1e-12)   # quill bottom = tool


class FakeExp:
    def __init__(self, rig, eid="e1"):
        self.id, self.kind, self.rig = eid, rig.kind, rig


class FakeStore:
    """get_session / iter_chunks of one recorded arm session (2 s at 1 kHz)."""

    def __init__(self):
        names = telemetry.names("flexible_arm")
        self.t = np.arange(0, 2, 1e-3)
        data = np.zeros((len(self.t), len(names)))
        col = {n: i for i, n in enumerate(names)}
        data[:, col["t"]] = self.t
        data[:, col["theta"]] = 0.5 * self.t
        data[:, col["q1"]] = 0.002
        data[:, col["theta_hat"]] = 0.5 * self.t + 0.1
        self.names, self.data = names, data

    def get_session(self, sid):
        from plant.rig import dumps_rig

        return {"id": sid, "rig": ARM.name, "rig_kind": "flexible_arm", "rate_hz": 1000.0, "rig_toml": dumps_rig(ARM),
                "channels": self.names}

    def iter_chunks(self, sid):
        for i in range(0, len(self.data), 700):
            yield self.data[i:i + 700]


@pytest.fixture
def view():
    from server.view3d import View3D

    v = View3D({"flexarm-default": ARM, "chula2-default": SCARA}, port=0)
    v.start()
    v._stop.set()          # the tests draw frames themselves (publish), no thread racing them
    v._thread.join(2)
    yield v
    v.close()


def feed_row(feed, **values):
    idx = telemetry.index(feed.kind)
    row = np.zeros(len(idx))
    for k, x in values.items():
        row[idx[k]] = x
    feed.on_rows(row[None, :], 0, 0)


def test_live_feed_moves_the_scene_and_noise_does_not(view):
    assert view.port and view.port > 0
    f = view.consumer(FakeExp(ARM))
    feed_row(f, theta=0.4, q1=0.003, setpoint=0.5)
    view.publish()
    n = view.snapshot()["nodes"]
    assert hub_yaw(n["/arm/hub"]["wxyz"]) == pytest.approx(0.4, abs=1e-6)
    assert n["/arm/setpoint"]["visible"] and hub_yaw(n["/arm/setpoint"]["wxyz"]) == pytest.approx(0.5, abs=1e-6)
    assert n["/arm/model"]["visible"] is False                    # live: no ghost
    frames = view.frames
    feed_row(f, theta=0.4 + 2e-4, q1=0.003, setpoint=0.5)         # below the 1 mrad threshold: nothing sent
    view.publish()
    assert view.frames == frames
    view.set_exaggeration(20)
    view.publish()
    tip = view.snapshot()["nodes"]["/arm/hub/beam"]["tip_drawn"][1]
    assert tip == pytest.approx(20 * view._arm.pose(0, [0.003, 0], 1)["tip_deflection"], rel=1e-3)
    with pytest.raises(ValueError):
        view.set_exaggeration(0.5)
    s = view.consumer(FakeExp(SCARA, "e2"))
    feed_row(s, theta1=0.6, theta2=-0.4, d3=0.2)
    view.publish()
    n = view.snapshot()["nodes"]
    assert hub_yaw(n["/scara/link1"]["wxyz"]) == pytest.approx(0.6, abs=1e-5)       # snapshot rounds to 1e-6
    assert hub_yaw(n["/scara/link1/link2"]["wxyz"]) == pytest.approx(-0.4, abs=1e-5)
    assert n["/scara/link1/link2/quill"]["position"][2] == pytest.approx(0.2 + SCARA.link3.stroke / 2)


def test_follow_draws_the_session_with_its_ghost_and_ends_with_its_owner(view):
    view.consumer(FakeExp(ARM))
    entry = view.load_session(FakeStore(), "s1")
    assert entry["ghost"] is not None and entry["t_last"] == pytest.approx(1.995)     # every 5th sample, across chunks
    assert np.diff(entry["pose"].t) == pytest.approx(0.005)
    me, other = object(), object()
    view.follow("s1", "flexible_arm", 1.0, speed=1.0, paused=True, owner=me)
    view.publish()
    snap = view.snapshot()
    n = snap["nodes"]
    assert hub_yaw(n["/arm/hub"]["wxyz"]) == pytest.approx(0.5, abs=1e-3)              # θ(1 s) = 0.5 rad
    assert n["/arm/model"]["visible"] and hub_yaw(n["/arm/model"]["wxyz"]) == pytest.approx(0.6, abs=1e-3)
    assert snap["sources"]["flexible_arm"].startswith("replay of session s1")
    # an analysis replaces the ghost with the model's prediction for this session
    view.set_ghost("flexible_arm", [0.0, 2.0], [[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], session="s1", label="model: nominal")
    view.publish()
    assert hub_yaw(view.snapshot()["nodes"]["/arm/model"]["wxyz"]) == pytest.approx(-0.5, abs=1e-3)
    with pytest.raises(ValueError):
        view.set_ghost("flexible_arm", [1.0, 0.5], [[0, 0, 0], [0, 0, 0]], session="s1")   # t must increase
    view.unfollow(other)                                      # another page cannot end this page's follow
    assert view.snapshot()["follow"]["session"] == "s1"
    view.unfollow(me)
    assert view.snapshot()["follow"] is None


def test_another_arm_rig_is_drawn_with_its_own_beam(view):
    longer = dataclasses.replace(ARM, name="flexarm-long", arm=dataclasses.replace(ARM.arm, length=1.2))
    f = view.consumer(FakeExp(longer))
    feed_row(f, theta=0.1)
    view.publish()
    n = view.snapshot()["nodes"]
    assert n["/arm/hub/beam"]["tip_drawn"][0] == pytest.approx(1.2, abs=1e-6)
    assert n["/arm/hub/beam/tip"]["position"][0] == pytest.approx(1.2, abs=1e-6)


def test_a_busy_port_moves_viser_to_the_next():
    from server.view3d import View3D

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        v = View3D({"flexarm-default": ARM}, port=busy).start()
        try:
            assert v.port != busy and v.port > busy
        finally:
            v.close()


def test_an_imported_arm_record_is_drawn_from_its_strains(view):
    from plant.flexarm.model import arm_model

    store = FakeStore()
    keep = ["t", "torque", "theta", "theta_dot", "eps1", "eps2", "eps3"]            # a measurement file's columns
    cols = [store.names.index(c) for c in keep]
    q = np.array([0.003, -0.0005])
    store.data[:, store.names.index("eps1"):store.names.index("eps3") + 1] = arm_model(ARM).C_eps @ q
    store.names, store.data = keep, store.data[:, cols]
    entry = view.load_session(store, "imported")
    assert entry["ghost"] is None                                        # no estimate recorded, no ghost
    assert entry["pose"].at(1.0)[1:] == pytest.approx(q, rel=1e-9)      # q̂ = C_ε⁺ε


@pytest.mark.parametrize("exaggeration", [1.0, 10.0, 50.0, 200.0])
def test_gauges_and_tip_are_drawn_on_the_beam_at_any_scale(exaggeration):
    """Issue 16: at ×50 the beam, tip mass and gauges looked apart. Each gauge lies on the drawn beam's
    centre line (the mean of its four section vertices, interpolated between stations) and the tip at its
    end, to well under the drawn thickness, at every exaggeration; the deflection is that of
    plant.flexarm.strain.deflection times the factor."""
    from plant.flexarm.strain import deflection
    from plant.rig import load_rig
    from server.view3d.drawing import BEAM_DRAWN_THICKNESS, ArmDrawing

    d = ArmDrawing(load_rig("flexarm-default"))
    q = np.array([0.01, 0.002])
    p = d.pose(0.3, q, exaggeration)
    centre = np.asarray(p["vertices"], float).reshape(-1, 4, 3).mean(axis=1)
    for (gx, gy, gz), xg in zip(p["gauges"], d.gauges):
        assert gx == pytest.approx(xg)
        assert abs(gy - np.interp(gx, centre[:, 0], centre[:, 1])) < 0.05 * BEAM_DRAWN_THICKNESS * max(1.0, exaggeration / 10)
        assert gy == pytest.approx(exaggeration * float(deflection(d.model, np.array([xg]), q)[0]), rel=1e-9)
    assert np.allclose(p["tip"], centre[-1], atol=1e-6)
