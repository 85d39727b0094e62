"""The live page in headless Chromium against a real server (sim driver): open with the token,
start an experiment, the plots' data change, a setpoint moves θ (and the 3D scene), a refused
setpoint and an unstable gain set show the server's words, Esc E-stops the run."""

from __future__ import annotations

import math
import time

import pytest

from e2ehelp import OPERATOR, chart_stats, dismiss_webgl_notice, shot, wait_until

pytestmark = pytest.mark.browser

# the thesis's printed K (appendix F): refused on the default rig (largest |λ| 14.3, docs/controllers.md)
THESIS_K = [18.2509, -152.2272, 694.8328, 23.4669, -62.0609, -61.2133]


def hub_angle(wxyz) -> float:
    return 2 * math.atan2(wxyz[3], wxyz[0])


def test_live_run_setpoint_gains_estop(server, page):
    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#rig option", state="attached")
    page.select_option(".view3d select", "1")  # full 3D detail for the screenshots (software WebGL defaults to half)
    assert "token=" not in page.url            # the token left the address bar; the tab keeps it
    assert page.input_value("#rig") == "flexarm-default"
    page.select_option("#controller", "lqr")
    assert page.locator("#sp-theta-lim").inner_text().endswith("limits -3.142 … 3.142 rad")

    page.click("#start")
    page.wait_for_selector("#exp-state[data-state=running]")
    exp_id = page.evaluate("window.armlab.live.exp.id")
    assert server.ok("GET", f"/api/experiments/{exp_id}")["state"] == "running"

    # the plots' data change over time: every plot's newest sample moves on and its point count grows
    first = wait_until(lambda: (s := chart_stats(page)) and all(c["points"] > 100 for c in s) and s,
                       what="data in all four plots")
    time.sleep(1.0)
    second = chart_stats(page)
    for a, b in zip(first, second):
        assert b["tLast"] > a["tLast"] + 0.5, (a, b)
        assert b["received"] > a["received"] + 500
    page.wait_for_selector("#health dd[data-key=rate]")
    assert "Hz" in page.inner_text("#health dd[data-key=rate]")

    # a refused setpoint: the server's words beside the setpoint form, the field marked
    page.fill("#sp-theta", "10")
    page.click("#sp-apply")
    page.wait_for_selector("#sp-error:not(:empty)")
    refused = server.rest("PUT", f"/api/experiments/{exp_id}/setpoint", json={"theta": 10}).json()
    assert page.inner_text("#sp-error") == refused["detail"][0]["msg"]       # "theta = 10.0: outside the …"
    assert page.get_attribute("#sp-theta", "aria-invalid") == "true"

    # a setpoint change moves θ, and the 3D scene's hub and beam with it
    scene0 = server.view3d()["nodes"]
    page.fill("#sp-theta", "0.5")
    # a quick move (0.3 s) bends the beam by several times its ringing at rest (a 0.8 s one only about
    # 0.01 m drawn, which the 3D view's frames can miss on a loaded machine)
    page.fill("#sp-duration", "0.3")
    page.click("#sp-apply")
    page.wait_for_selector("#sp-error:empty", state="attached")
    seen = []

    def bend():
        snap = server.view3d()
        seen.append((snap["frames"], snap["nodes"]["/arm/hub/beam"]["tip_drawn"][1]))
        return abs(seen[-1][1] - scene0["/arm/hub/beam"]["tip_drawn"][1]) > 0.01
    try:
        bent = wait_until(bend, timeout=10, every=0.02, what="the drawn beam to bend during the move")  # it rings on
    except AssertionError as exc:
        raise AssertionError(f"{exc}; (frames, tip y) seen: {seen[::max(1, len(seen) // 40)]}") from None

    assert bent
    dismiss_webgl_notice(page)
    shot(page, "live-moving", full_page=False)
    theta = wait_until(lambda: (v := chart_stats(page)[0]["last"].get("theta")) is not None and abs(v - 0.5) < 0.02 and v,
                       timeout=8, what="θ in the plot to reach 0.5 rad")
    assert abs(theta - 0.5) < 0.02
    hub = wait_until(lambda: abs(hub_angle(server.view3d()["nodes"]["/arm/hub"]["wxyz"]) - 0.5) < 0.03,
                     timeout=10, what="the 3D hub at 0.5 rad")
    assert hub and abs(hub_angle(scene0["/arm/hub"]["wxyz"])) < 0.05
    dismiss_webgl_notice(page)
    shot(page, "live-after-setpoint")

    # the gains panel refuses an unstable set with the server's message; the old gains stay
    designed = server.ok("GET", f"/api/experiments/{exp_id}/gains")["gains"]
    page.select_option("#gains-mode", "gains")
    page.fill("#gains-json", f'{{"K": {THESIS_K}}}')
    page.click("#gains-apply")
    page.wait_for_selector("#gains-error:not(:empty)")
    server_says = server.rest("PUT", f"/api/experiments/{exp_id}/gains", json={"gains": {"K": THESIS_K}}).json()
    msg = page.inner_text("#gains-error")
    assert msg == server_says["detail"][0]["msg"]
    assert "closed loop unstable" in msg and "largest closed-loop eigenvalue magnitude" in msg
    gains = server.ok("GET", f"/api/experiments/{exp_id}/gains")["gains"]
    assert gains["K"] == designed["K"]                                  # still the default design
    # (the default design depends on the rig's default mode set, 2 pinned-free modes since issue 14:
    # docs/controllers.md's 39.251, … is for a rig file pinning clamped-free modes)
    shot(page, "live-gains-refused", full_page=True)

    # E-stop from the keyboard: Esc stops the run (reason estop) and latches
    page.locator("#sp-theta").focus()
    page.keyboard.press("Escape")
    page.wait_for_selector("#exp-state[data-reason=estop]")
    e = server.ok("GET", f"/api/experiments/{exp_id}")
    assert (e["state"], e["end_reason"]) == ("stopped", "estop")
    page.wait_for_selector("#latch:not([hidden])")
    shot(page, "live-estop", full_page=False)
    page.click("#latch-reset")
    page.wait_for_selector("#latch[hidden]", state="attached")
    assert server.ok("GET", "/api/status")["estop"]["latched"] is False


def test_estop_button_is_first_in_tab_order_and_works(server, page):
    exp = server.ok("POST", "/api/experiments", json={"rig": "flexarm-default", "controller": "pd"})
    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#exp-state[data-state=running]")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "estop"
    page.keyboard.press("Enter")
    page.wait_for_selector("#exp-state[data-reason=estop]")
    assert server.ok("GET", f"/api/experiments/{exp['id']}")["end_reason"] == "estop"


def test_viewer_sees_operator_controls_disabled_with_the_reason(server, page):
    """The viewer's page: every operator control disabled, its tooltip and a note beside it saying why;
    the E-stop refused in words (not sent: the policy of docs/dashboard.md, no latch); the
    server refuses the same requests (403) whatever the page shows."""
    from e2ehelp import VIEWER

    # no experiment running: on the loaded VM a live page streaming 1 kHz with the software-GL 3D view
    # starved Playwright's polling for minutes; the controls and the E-stop do not need a run
    page.goto(server.url("/", VIEWER), wait_until="domcontentloaded")    # not the 3D frame's load: slow on a busy VM
    page.wait_for_selector("body[data-role=viewer]")
    page.wait_for_selector("#rig option", state="attached")
    page.wait_for_selector("#gains-apply", state="attached")
    for sel in ("#start", "#stop", "#sp-apply", "#sp-theta", "#sp-duration", "#gains-apply", "#gains-json", "#latch-reset"):
        el = page.locator(sel)
        assert el.is_disabled(), sel
        assert "needs the operator token" in el.get_attribute("title").lower(), sel
    for sel in ("#start", "#stop", "#sp-apply", "#gains-apply"):
        assert page.locator(f"{sel} + .role-note").inner_text() == "needs the operator token", sel
    # the page re-enabling a control (a status poll, a new experiment) does not undo it
    page.evaluate("document.getElementById('sp-apply').disabled = false")
    page.wait_for_function("document.getElementById('sp-apply').disabled === true")
    assert "viewer token" in page.inner_text("#role-banner")

    page.click("#estop", force=True)         # aria-disabled: Playwright would wait for "enabled"; a user can click
    msg = page.locator("#estop-viewer")
    msg.wait_for(state="visible")
    assert "needs the operator token" in msg.inner_text() and "hardware E-stop" in msg.inner_text()
    assert "FAILED" not in page.inner_text("#toast")
    page.keyboard.press("Escape")
    assert server.ok("GET", "/api/status")["estop"]["latched"] is False                # nothing was sent
    assert server.rest("POST", "/api/estop", token=VIEWER).status_code == 403         # the server agrees
    assert server.rest("POST", "/api/experiments", token=VIEWER,
                       json={"rig": "flexarm-default", "controller": "pd"}).status_code == 403

    page.goto(server.url("/#/sessions", VIEWER), wait_until="domcontentloaded")
    page.wait_for_selector("#imp-submit")
    assert page.locator("#imp-submit").is_disabled()
    shot(page, "viewer-sessions", full_page=False)


def test_operator_sees_the_controls_enabled(server, page):
    page.goto(server.url("/", OPERATOR), wait_until="domcontentloaded")
    page.wait_for_selector("body[data-role=operator]")
    page.wait_for_selector("#rig option", state="attached")
    assert not page.locator("#start").is_disabled()
    assert page.locator(".role-note").count() == 0 and page.locator("#role-banner").is_hidden()


def test_esc_inside_the_3d_view_stops_the_run(server, page):
    exp = server.ok("POST", "/api/experiments", json={"rig": "flexarm-default", "controller": "pd"})
    page.goto(server.url("/", OPERATOR))
    page.wait_for_selector("#exp-state[data-state=running]")
    page.frame_locator("iframe.view3d-frame").locator("canvas[data-engine]").first.click()   # focus into viser
    assert page.evaluate("document.activeElement.tagName") == "IFRAME"
    page.keyboard.press("Escape")
    page.wait_for_selector("#exp-state[data-reason=estop]")
    assert server.ok("GET", f"/api/experiments/{exp['id']}")["end_reason"] == "estop"
