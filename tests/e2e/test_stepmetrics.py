"""Unit tests of frontend/lib/stepmetrics.js (the comparison's metrics), run in Chromium on
signals whose metrics are known: a second-order step response (overshoot e^{−πζ/√(1−ζ²)}, rise and
settling times computed here independently with numpy on a fine grid), a sinusoid's RMS, the step
found from events or from the setpoint channel."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def metrics(browser_context, server):
    page = browser_context.new_page()
    page.goto(server.url("/styles.css", None))     # any page of the server: the module loads from the same origin

    def call(fn: str, *args):
        return page.evaluate("""async ([fn, args]) => {
            const m = await import('/lib/stepmetrics.js');
            const out = m[fn](...args);
            return JSON.stringify(out instanceof Float64Array ? Array.from(out) : out,
                                  (k, v) => (typeof v === 'number' && !Number.isFinite(v) ? String(v) : v));
        }""", [fn, list(args)])

    yield lambda fn, *a: json.loads(call(fn, *a))
    page.close()


def second_order(zeta: float, wn: float, t: np.ndarray) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta**2)


def reference_metrics(t, y, band=0.02):
    """The same definitions, written independently: first crossings, last exit from the band."""
    t10 = t[np.argmax(y >= 0.1)]
    t90 = t[np.argmax(y >= 0.9)]
    outside = np.nonzero(np.abs(y - 1) > band)[0]
    return t90 - t10, (y.max() - 1) * 100, t[outside[-1] + 1]


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_step(metrics, zeta):
    wn, t0, a, b = 8.0, 0.5, 0.2, 1.2                      # a step 0.2 → 1.2 rad at t = 0.5 s
    t = np.arange(0, 6, 1e-3)
    tau = np.clip(t - t0, 0, None)
    y = a + (b - a) * np.where(t >= t0, second_order(zeta, wn, tau), 0.0)
    got = metrics("stepMetrics", t.tolist(), y.tolist(), {"t0": t0, "from": a, "to": b})
    fine = np.arange(0, 5.5, 1e-5)
    rise, over, settle = reference_metrics(fine, second_order(zeta, wn, fine))
    assert got["overshoot_pct"] == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), abs=0.05)
    assert got["overshoot_pct"] == pytest.approx(over, abs=0.05)
    assert got["rise_time"] == pytest.approx(rise, abs=2e-4)
    assert got["settling_time"] == pytest.approx(settle, abs=2e-3)
    assert abs(got["final_error"]) < 1e-3


def test_not_settled_and_residual_vibration(metrics):
    t = np.arange(0, 3, 1e-3)
    y = np.where(t >= 1, 1.0, 0.0) + 0.1 * np.cos(2 * np.pi * 4 * t) * (t >= 1)     # outside ±2 % at the end
    got = metrics("stepMetrics", t.tolist(), y.tolist(), {"t0": 1.0, "from": 0.0, "to": 1.0})
    assert got["settling_time"] is None and got["residual_vibration"] is None
    # a clean step with a vibration channel: RMS of A sin is A/√2 over whole periods
    v = 0.003 * np.sin(2 * np.pi * 5 * t)
    got = metrics("stepMetrics", t.tolist(), np.where(t >= 1, 1.0, 0.0).tolist(), {"t0": 1.0, "from": 0.0, "to": 1.0},
                  {"vibration": v.tolist()})
    assert got["settling_time"] == pytest.approx(0.0, abs=1e-3) and got["rise_time"] == pytest.approx(0.0, abs=1e-3)
    assert got["residual_vibration"] == pytest.approx(0.003 / math.sqrt(2), rel=1e-3)


def test_first_step_from_events_and_from_the_channel(metrics):
    t = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    sp = [0.1, 0.1, 0.1, 0.4, 0.7, 0.7]
    events = [{"t": 0.2, "kind": "gains", "payload": {}},
              {"t": 0.9, "kind": "setpoint", "payload": {"theta": 0.7, "duration": 1.0, "t0": 1.02}}]
    step = metrics("firstStep", events, ["theta"], {"t": t, "sp": {"theta": sp}})
    assert step == {"t0": 1.02, "key": "theta", "from": 0.1, "to": 0.7, "source": "event"}
    step = metrics("firstStep", [], ["theta"], {"t": t, "sp": {"theta": sp}})
    assert step == {"t0": 1.5, "key": "theta", "from": 0.1, "to": 0.7, "source": "channel"}
    # SCARA: the joint that moves most is the one compared
    step = metrics("firstStep", [{"t": 1, "kind": "setpoint", "payload": {"theta1": 0.05, "theta2": -0.5, "d3": 0.2, "t0": 1.1}}],
                   ["theta1", "theta2", "d3"], {"t": [0, 1, 2], "sp": {"theta1": [0, 0, 0], "theta2": [0, 0, 0], "d3": [0.2, 0.2, 0.2]}})
    assert (step["key"], step["to"]) == ("theta2", -0.5)
    assert metrics("firstStep", [], ["theta"], {"t": [0, 1], "sp": {"theta": [0.3, 0.3]}}) is None


def test_resample(metrics):
    out = metrics("resample", [0, 1, 2], [0, 10, 30], [-0.5, 0, 0.5, 1.5, 2, 2.5])
    assert out[1:5] == pytest.approx([0, 5, 20, 30]) and out[0] == "NaN" and out[5] == "NaN"
