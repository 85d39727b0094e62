"""The 3D view: the viser scene holds the beam, hub, gauges, tip and SCARA nodes, and they move
when telemetry changes (asserted through the server-side scene state, GET /api/view3d); the
page embeds viser through the lab server, whose relay refuses a socket without a token."""

from __future__ import annotations

import json
import math
import time

import pytest

from e2ehelp import OPERATOR, VIEWER, dismiss_webgl_notice, shot, wait_until

pytestmark = pytest.mark.browser

ARM_NODES = ["/arm", "/arm/hub", "/arm/hub/disc", "/arm/hub/beam", "/arm/hub/beam/gauge1", "/arm/hub/beam/gauge2",
             "/arm/hub/beam/gauge3", "/arm/hub/beam/tip", "/arm/model", "/arm/model/beam"]
SCARA_NODES = ["/scara", "/scara/link1", "/scara/link1/link2", "/scara/link1/link2/quill",
               "/scara/model/link1/link2/quill"]


def yaw_of(wxyz) -> float:
    return 2 * math.atan2(wxyz[3], wxyz[0])


def test_scene_nodes_and_the_scara_moving(server, page):
    snap = server.view3d()
    assert set(ARM_NODES + SCARA_NODES) <= set(snap["nodes"])
    assert snap["port"] != int(server.base.rsplit(":", 1)[1]) and 30 <= snap["rate_hz"] <= 60
    gauges = [snap["nodes"][f"/arm/hub/beam/gauge{k}"]["position"][0] for k in (1, 2, 3)]
    assert gauges == pytest.approx([0.05, 0.25, 0.50])            # the rig file's gauge positions, m

    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#rig option", state="attached")
    page.select_option("#rig", "chula2-default")
    page.select_option("#controller", "computed-torque")
    page.click("#start")
    page.wait_for_selector("#exp-state[data-state=running]")
    # the embedded viser client is connected through the relay
    wait_until(lambda: server.view3d()["clients"] >= 1, what="the page's viser client to connect")
    before = server.view3d()["nodes"]
    page.fill("#sp-theta1", "0.6")
    page.fill("#sp-theta2", "-0.4")
    page.fill("#sp-d3", "0.2")
    page.fill("#sp-duration", "1")
    page.click("#sp-apply")

    def at_target():
        n = server.view3d()["nodes"]
        return (abs(yaw_of(n["/scara/link1"]["wxyz"]) - 0.6) < 0.02
                and abs(yaw_of(n["/scara/link1/link2"]["wxyz"]) + 0.4) < 0.02
                and abs(n["/scara/link1/link2/quill"]["position"][2] - (0.2 + 0.25)) < 0.01) and n

    after = wait_until(at_target, timeout=8, what="the SCARA's links at the setpoint")
    assert abs(yaw_of(before["/scara/link1"]["wxyz"])) < 0.02
    assert after["/scara/link1/link2"]["position"][0] == pytest.approx(0.7, abs=1e-6)   # a₁ from the rig file
    assert "live experiment" in server.view3d()["sources"]["scara"]
    dismiss_webgl_notice(page)
    shot(page, "live-scara")


def test_exaggeration_slider_sets_the_shared_view(server, page):
    exp = server.ok("POST", "/api/experiments", json={"rig": "flexarm-default", "controller": "pd"})
    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#exp-state[data-state=running]")
    server.ok("PUT", f"/api/experiments/{exp['id']}/setpoint", json={"theta": 0.3, "duration": 0})
    page.evaluate("""() => { const s = document.querySelector('.view3d input[type=range]');
                              s.value = '40'; s.dispatchEvent(new Event('change')); }""")
    wait_until(lambda: server.view3d()["exaggeration"] == 40, what="exaggeration 40")
    page.evaluate("""() => { const s = document.querySelector('.view3d input[type=range]');
                              s.value = '5'; s.dispatchEvent(new Event('change')); }""")
    wait_until(lambda: server.view3d()["exaggeration"] == 5, what="exaggeration back to 5")


def test_view3d_socket_refuses_bad_commands_in_words(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    ws_base = server.base.replace("http://", "ws://")
    with pytest.raises(InvalidStatus):
        connect(f"{ws_base}/ws/view3d", open_timeout=5).close()
    with connect(f"{ws_base}/ws/view3d?token={VIEWER}", open_timeout=5) as ws:
        assert json.loads(ws.recv(timeout=5))["type"] == "state"
        ws.send(json.dumps({"exaggeration": 1000}))
        err = json.loads(ws.recv(timeout=5))
        assert err == {"type": "error", "field": "exaggeration",
                       "msg": "exaggeration = 1000: Input should be less than or equal to 200"}
        ws.send(json.dumps({"follow": {"session": "0" * 32, "position": 0}}))
        err = json.loads(ws.recv(timeout=5))
        assert err["type"] == "error" and "no session" in err["msg"]
        assert server.view3d()["exaggeration"] == 5 and server.view3d()["follow"] is None


def test_viser_page_and_relay_need_the_token(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    page = server.http.get("/viser/")
    assert page.status_code == 200 and "Viser" in page.text
    ws_base = server.base.replace("http://", "ws://")
    with pytest.raises(InvalidStatus):
        connect(f"{ws_base}/viser", subprotocols=["viser-v1"], open_timeout=5).close()
    with pytest.raises(InvalidStatus):
        connect(f"{ws_base}/viser?token=wrong-token", open_timeout=5).close()
    import viser

    with connect(f"{ws_base}/viser?token={VIEWER}", subprotocols=[f"viser-v{viser.__version__}"],
                 open_timeout=5, max_size=None) as ws:
        first = ws.recv(timeout=5)          # viser's scene state, relayed (msgpack, binary)
        assert isinstance(first, bytes) and len(first) > 0


def steady(pg, count, near: float, timeout: float = 60.0) -> list[float]:
    """Frame rates of successive 2 s windows, until one reaches ``near`` or ``timeout`` s have passed."""
    rates, t0 = [], time.monotonic()
    while not rates or (rates[-1] < near and time.monotonic() - t0 < timeout):
        rates.append(pg.evaluate(count))
    return rates


def test_the_frame_cap_limits_the_3d_views_animation_frames(server, page):
    """Software WebGL (as here): the dashboard asks viser's page for 10 frames a second; the page's
    injected cap delivers that many animation frames, and ``maxFps`` absent leaves the display rate."""
    page.goto(server.url("/", OPERATOR))
    frame = page.locator("iframe.view3d-frame")
    frame.wait_for()
    assert "maxFps=10" in frame.get_attribute("src")
    fps_select = page.locator(".view3d-head select").nth(1)
    assert fps_select.input_value() == "10"

    count = """() => new Promise((resolve) => { let n = 0; const t0 = performance.now();
        const tick = () => { n += 1; if (performance.now() - t0 < 2000) requestAnimationFrame(tick);
                             else resolve(n / ((performance.now() - t0) / 1000)); };
        requestAnimationFrame(tick); })"""
    capped = page.context.new_page()
    try:
        capped.goto(server.url("/viser/?maxFps=10", OPERATOR))
        assert capped.evaluate("window.__armlabMaxFps") == 10
        # viser's client takes the main thread for seconds as it starts (longer on a loaded machine): measure
        # 2 s windows until one comes near the cap, up to a minute
        rates = steady(capped, count, near=6)
        # the cap is an upper bound, which load only makes easier to meet
        assert all(r <= 11 for r in rates), rates
        capped.goto(server.url("/viser/", OPERATOR))
        # without maxFps the page keeps the browser's own requestAnimationFrame: nothing stands between it and
        # the display rate (a fact about the page, not about how fast a loaded machine draws)
        assert capped.evaluate("window.__armlabMaxFps === undefined")
        assert "[native code]" in capped.evaluate("String(window.requestAnimationFrame)")
        free = max(steady(capped, count, near=20))
        if free > 20:   # a machine that draws freely at > 20 fps must also give the capped page close to its 10
            assert max(rates) >= 6, (rates, free)
    finally:
        capped.close()
    # choosing "display" reloads the frame without a cap
    fps_select.select_option("0")
    try:
        wait_until(lambda: "maxFps" not in (frame.get_attribute("src") or ""), what="the frame reloaded uncapped")
    finally:
        page.evaluate("localStorage.removeItem('armlab_3d_fps')")     # later tests get the default again
