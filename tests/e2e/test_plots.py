"""The plots work like the tools lab users know (issue 16), run in Chromium on frontend/components/plot.js:
drag to zoom, double-click to reset, linked time axes, one shared time cursor that snaps to a sample,
arrow keys step it by a sample (Shift: a twentieth of the span shown), a gap in the data drawn as a gap
(the canvas has no line pixels there) in a static plot and in the live strip chart.

The expected values are computed here from the data and the mouse positions (uPlot's own
`posToVal` is not used for the expectations: the plot's pixel box is read from the DOM)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.browser

N = 10000                # 10 s at 1 kHz
DT = 1e-3


@pytest.fixture
def plots(browser_context, server):
    page = browser_context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url("/styles.css", None))      # a page of the server: the modules load from its origin
    page.evaluate("""async ([n, dt]) => {
        document.head.innerHTML = '<link rel="stylesheet" href="/vendor/uplot/uPlot.min.css"><link rel="stylesheet" href="/styles.css">';
        document.body.innerHTML = '<div id="box" style="width: 800px"></div>';
        await new Promise((r) => setTimeout(r, 100));
        const m = await import('/components/plot.js');
        const link = new m.TimeLink();
        const x = new Float64Array(n), a = new Float64Array(n), b = new Float64Array(n);
        for (let i = 0; i < n; i++) { x[i] = i * dt; a[i] = Math.sin(x[i]); b[i] = 2 * Math.cos(x[i]); }
        const box = document.getElementById('box');
        const p1 = new m.Plot(box, { title: 'one', yLabel: 'a (rad)', link, series: [{ label: 'a', color: '#1f5fbf' }] });
        const p2 = new m.Plot(box, { title: 'two', yLabel: 'b (rad)', link, series: [{ label: 'b', color: '#d9480f' }] });
        p1.setData(x, [a]);
        p2.setData(x, [b]);
        window.t = { m, link, p1, p2, x };
    }""", [N, DT])
    yield page
    page.close()
    assert not errors, errors


def state(page) -> dict:
    return json.loads(page.evaluate("""() => JSON.stringify({
        zoom: t.link.zoom, cursor: t.link.cursor,
        x1: [t.p1.u.scales.x.min, t.p1.u.scales.x.max], x2: [t.p2.u.scales.x.min, t.p2.u.scales.x.max],
        y1: [t.p1.u.scales.y.min, t.p1.u.scales.y.max],
        c1: t.p1.cursorEl.hidden ? null : t.p1.cursorEl.getBoundingClientRect().left,
        c2: t.p2.cursorEl.hidden ? null : t.p2.cursorEl.getBoundingClientRect().left,
        text: t.p2.cursorOut.textContent })"""))


def over_box(page, which: str = "p1") -> dict:
    return json.loads(page.evaluate(f"JSON.stringify(t.{which}.u.over.getBoundingClientRect())"))


def test_drag_zooms_both_plots_and_double_click_resets(plots):
    page = plots
    s0 = state(page)
    assert s0["x1"] == pytest.approx([0, (N - 1) * DT]) and s0["zoom"] is None
    box = over_box(page)
    y = box["top"] + box["height"] / 2
    xa, xb = box["left"] + 0.25 * box["width"], box["left"] + 0.5 * box["width"]
    page.mouse.move(xa, y)
    page.mouse.down()
    page.mouse.move((xa + xb) / 2, y)
    page.mouse.move(xb, y)
    page.mouse.up()
    s = state(page)
    span = (N - 1) * DT
    want = [0.25 * span, 0.5 * span]
    assert s["zoom"] == pytest.approx(want, abs=span / box["width"] * 1.5)      # within a pixel or so
    assert s["x1"] == pytest.approx(s["zoom"]) and s["x2"] == pytest.approx(s["zoom"])   # linked axes
    # the y axis fits the data in view: sin on [2.5, 5] s spans [sin(3π/2), sin 2.5] = [-1, 0.598]
    lo, hi = -1.0, np.sin(s["zoom"][0])
    pad = 0.05 * (hi - lo)
    assert s["y1"] == pytest.approx([lo - pad, hi + pad], abs=0.01)
    page.mouse.dblclick(box["left"] + 0.7 * box["width"], y)
    s = state(page)
    assert s["zoom"] is None and s["x1"] == pytest.approx([0, span]) and s["x2"] == pytest.approx([0, span])


def test_one_cursor_snaps_to_a_sample_and_steps_with_the_keys(plots):
    page = plots
    box = over_box(page)
    span = (N - 1) * DT
    page.mouse.click(box["left"] + 0.4 * box["width"], box["top"] + 20)
    s = state(page)
    t = s["cursor"]
    assert t == pytest.approx(0.4 * span, abs=span / box["width"] * 1.5)
    assert abs(t / DT - round(t / DT)) < 1e-6                            # on a sample
    assert s["c1"] is not None and s["c1"] == pytest.approx(s["c2"], abs=0.5)   # the same time on both plots
    assert s["c1"] == pytest.approx(box["left"] + t / span * box["width"], abs=1.5)
    i = round(t / DT)
    head, _, value = s["text"].partition(": b ")                          # the value under it, in the other plot
    assert float(head.removeprefix("t = ").removesuffix(" s")) == pytest.approx(t, abs=1e-3)
    assert float(value) == pytest.approx(2 * np.cos(i * DT), abs=1e-3)

    page.keyboard.press("ArrowRight")                                    # the plot took focus with the click
    assert state(page)["cursor"] == pytest.approx((i + 1) * DT)
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowLeft")
    assert state(page)["cursor"] == pytest.approx((i - 1) * DT)
    page.keyboard.press("Shift+ArrowRight")                              # a step: a twentieth of the span shown
    assert state(page)["cursor"] == pytest.approx((i - 1) * DT + span / 20)
    page.keyboard.press("End")
    assert state(page)["cursor"] == pytest.approx(span)
    page.keyboard.press("+")                                             # zoom in about the cursor, by keys
    s = state(page)
    assert s["zoom"][1] == pytest.approx(span) and s["zoom"][0] == pytest.approx(span / 2)
    page.keyboard.press("0")
    assert state(page)["zoom"] is None


def line_pixels(page, which: str, t: float) -> int:
    """Non-background pixels of the series colour in the plot's canvas column at time t."""
    return page.evaluate("""([which, t]) => {
        const u = window.t[which].u;
        const ctx = u.ctx;
        const x = Math.round(u.valToPos(t, 'x', true));
        const { top, height } = u.bbox;
        const d = ctx.getImageData(x, top, 1, height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && d[i] < 120 && d[i + 2] > 150) n++;   // blue
        return n;
    }""", [which, t])


def test_a_gap_is_drawn_as_a_gap(plots):
    page = plots
    page.evaluate("""() => {
        const n = 1000, x = new Float64Array(n), y = new Array(n);
        for (let i = 0; i < n; i++) { x[i] = i * 0.01; y[i] = x[i] >= 4 && x[i] < 6 ? null : 0.5; }
        t.p1.setData(x, [y]);
    }""")
    assert line_pixels(page, "p1", 2.0) > 0 and line_pixels(page, "p1", 8.0) > 0
    assert line_pixels(page, "p1", 5.0) == 0

    # the live strip chart: 3 s of samples, nothing for 2 s (lost), then 3 s more
    page.evaluate("""async () => {
        const box = document.getElementById('box');
        const s = new t.m.StripChart(box, { title: 'live', yLabel: 'θ (rad)', windowS: 10,
            series: [{ key: 'theta', label: 'θ', color: '#1f5fbf' }] });
        const push = (t0, t1) => { const tt = [], v = []; for (let k = t0; k < t1; k += 0.001) { tt.push(k); v.push(0.5); } s.push({ t: tt, theta: v }); };
        push(0, 3); push(5, 8);
        window.t.s = s;
        await new Promise((r) => setTimeout(r, 200));
    }""")
    data = json.loads(page.evaluate("JSON.stringify(Array.from(t.s.u.data[1]))"))
    assert None in data
    assert line_pixels(page, "s", 1.5) > 0 and line_pixels(page, "s", 6.5) > 0
    assert line_pixels(page, "s", 4.0) == 0


def test_the_weights_form_round_trips_at_full_precision(plots):
    """A positive semidefinite Q with a near-zero eigenvalue: rounded to 6 digits (the old pre-fill) it
    is indefinite (numpy's eigvalsh says so); the form's text reads back as exactly the same doubles."""
    rng = np.random.default_rng(7)
    m = rng.normal(size=(5, 1))
    q = m @ m.T                                                       # rank 1: four eigenvalues 0 (e.g. Q = CᵀC)
    q = (q + q.T) / 2
    rounded = np.array([[float(f"{v:.6g}") for v in row] for row in q])
    assert np.linalg.eigvalsh(rounded).min() < -1e-12                 # why rounding was refused
    back = json.loads(plots.evaluate("""async (q) => {
        const g = await import('/components/gains.js');
        return JSON.stringify(JSON.parse(g.compactJson({ Q: g.diagIfDiagonal(q), R: 0.1 })));
    }""", q.tolist()))
    assert np.array_equal(np.array(back["Q"]), q) and back["R"] == 0.1
    assert np.linalg.eigvalsh(np.array(back["Q"])).min() >= -1e-12 * np.abs(q).max()
