"""Dashboard rendering cost in Chromium: frames per second and main-thread busy fraction.

A real lab server (``armlab serve``, sim driver) runs the flexible arm under LQR at 1 kHz; the
live page streams every sample (full rate, 50 WebSocket messages/s) into its four plots while
the embedded 3D view (viser, published at 30 Hz) shows the beam moving: a ±0.5 rad setpoint
move every 3 s keeps plots and scene changing. Chromium is Debian's ``/usr/bin/chromium``,
headless, with software WebGL (SwiftShader: no GPU here), at 1440 × 1000.

Measured over ``--seconds`` (30) after a 3 s warm-up:

* ``fps``: animation frames the page drew per second (a ``requestAnimationFrame`` counter in the page)
* ``main_thread_busy``: fraction of wall time the renderer's main thread ran tasks
  (Chrome DevTools Protocol ``Performance.getMetrics`` ``TaskDuration`` delta / wall time; the
  3D view's frame is same-origin, so its work is on the same thread and counted)
* ``long_tasks`` / ``long_task_ms``: tasks over 50 ms (``PerformanceObserver``, type longtask)
* ``samples_per_s``: telemetry samples that reached each plot per second (1000 = keeping up; more
  while a backlog from the page's start drains)

Goal (issue 7): fps ≥ 50, main_thread_busy ≤ 0.30. One JSON object on stdout.

    .venv/bin/python bench/browser.py [--seconds 30] [--without-3d]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]
GPU_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
OP = "operator-token-bench"

PROBE = """() => {
  window.__bench = { frames: 0, longTasks: 0, longMs: 0, t0: performance.now() };
  const tick = () => { window.__bench.frames++; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) { window.__bench.longTasks++; window.__bench.longMs += e.duration; }
  }).observe({ type: 'longtask', buffered: false });
}"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def task_duration(cdp) -> float:
    return next(m["value"] for m in cdp.send("Performance.getMetrics")["metrics"] if m["name"] == "TaskDuration")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--without-3d", action="store_true", help="hide the 3D view's frame (to see what it costs)")
    ap.add_argument("--gpu-compositing", action="store_true",
                    help="composite on SwiftShader in the GPU process (no --disable-gpu): as on a machine with a GPU, "
                         "the WebGL frame is not read back on the page's main thread")
    ap.add_argument("--max-fps", type=int, default=None,
                    help="the 3D view's frame cap (0: the display rate); default: the dashboard's own choice "
                         "(10 with software WebGL, as here)")
    args = ap.parse_args()
    if not Path(CHROMIUM).exists():
        print(json.dumps({"error": f"{CHROMIUM} missing: apt-get install chromium"}))
        return 2
    from playwright.sync_api import sync_playwright

    port = free_port()
    data = tempfile.mkdtemp(prefix="armlab-bench-")
    env = {**os.environ, "ARMLAB_OPERATOR_TOKEN": OP, "ARMLAB_VIEWER_TOKEN": "viewer-token-bench",
           "ARMLAB_DATA_DIR": data, "ARMLAB_VISER_PORT": str(free_port()), "ARMLAB_RECORD_SESSIONS": "false",
           "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))}
    proc = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port), "--log-level", "warning"],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    http = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {OP}"}, timeout=30)
    try:
        for _ in range(300):
            try:
                if http.get("/api/health").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        exp = http.post("/api/experiments", json={"rig": "flexarm-default", "driver": "sim", "controller": "lqr"}).json()
        with sync_playwright() as pw:
            flags = ([a for a in ARGS if a != "--disable-gpu"] + GPU_ARGS) if args.gpu_compositing else ARGS
            ctx = pw.chromium.launch_persistent_context(tempfile.mkdtemp(prefix="armlab-chromium-"),
                                                        executable_path=CHROMIUM, headless=True, args=flags,
                                                        viewport={"width": 1440, "height": 1000})
            if args.max_fps is not None:
                ctx.add_init_script(f"try {{ localStorage.setItem('armlab_3d_fps', '{int(args.max_fps)}') }} catch (e) {{}}")
            page = ctx.new_page()
            page.goto(f"{base}/?token={OP}")
            page.wait_for_selector("#exp-state[data-state=running]", timeout=30000)
            frame_src = page.get_attribute(".view3d-frame", "src")
            if args.without_3d:
                page.evaluate("document.querySelector('.view3d-frame').remove()")
            cdp = ctx.new_cdp_session(page)
            cdp.send("Performance.enable", {"timeMode": "threadTicks"})
            sign, next_move = 1.0, 0.0

            def drive(until: float) -> None:
                nonlocal sign, next_move
                while time.monotonic() < until:
                    if time.monotonic() >= next_move:
                        http.put(f"/api/experiments/{exp['id']}/setpoint", json={"theta": 0.5 * sign, "duration": 1.0})
                        sign, next_move = -sign, time.monotonic() + 3.0
                    time.sleep(0.05)

            drive(time.monotonic() + 3.0)                                    # warm-up
            page.evaluate(PROBE)
            rec0 = page.evaluate("window.armlab.live.charts.stats()[0].received")
            frames0 = http.get("/api/view3d").json()["frames"]
            busy0, t0 = task_duration(cdp), time.monotonic()
            drive(t0 + args.seconds)
            busy1, t1 = task_duration(cdp), time.monotonic()
            probe = page.evaluate("({...window.__bench, now: performance.now()})")
            rec1 = page.evaluate("window.armlab.live.charts.stats()[0].received")
            lost = page.evaluate("window.armlab.live.stream.lostMessages")
            frames1 = http.get("/api/view3d").json()["frames"]
            version = ctx.browser.version if ctx.browser else None
            ctx.close()
        wall = t1 - t0
        out = {
            "fps": round(probe["frames"] / ((probe["now"] - probe["t0"]) / 1000.0), 1),
            "main_thread_busy": round((busy1 - busy0) / wall, 3),
            "long_tasks": probe["longTasks"],
            "long_task_ms": round(probe["longMs"], 1),
            "samples_per_s": round((rec1 - rec0) / wall, 1),
            "messages_lost": lost,
            "view3d_frames_per_s": round((frames1 - frames0) / wall, 1),
            "with_3d": not args.without_3d,
            "view3d_frame": frame_src,
            "gpu_compositing": args.gpu_compositing,
            "seconds": round(wall, 1),
            "chromium": version,
            "load_average": [round(x, 2) for x in os.getloadavg()],
            "cpus": os.cpu_count(),
        }
        print(json.dumps(out))
        return 0
    finally:
        try:
            http.post(f"/api/estop")
        except Exception:
            pass
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    sys.exit(main())
