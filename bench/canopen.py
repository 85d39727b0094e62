"""CANopen timing: served runs against the device emulator, idle and with one core kept busy.

Each run is a whole served experiment (the real app and its loop process, the
``canopen`` driver, the emulator in its own process on the socket-pair bus,
``drivers.canpair``), the flexible arm at 1 kHz under PD control, for
``--seconds`` (60). The second run has another process spinning (``while
True: pass``) for its whole length. Prints one JSON object.

Keys (issue 17), each also with the suffix ``_busy`` for the loaded run:
``sync_p50_us``, ``sync_p99_us``, ``sync_p999_us``, ``sync_max_us`` — the
interval between consecutive SYNCs *as the device sees them* (arrival times
in the emulator process, every SYNC of the run); ``stale_fraction`` — cycles
whose measurement was not fresh over all cycles; ``late_frames`` — TPDOs
that arrived after their cycle's wait and were used one cycle later;
``lost_frames`` — TPDOs the emulator sent that the driver never received;
``timeouts`` — 1 if the run ended in ``driver-timeout``, else 0 (its
``end_reason`` and ``seconds_run`` are reported too). Extra keys: the
scheduler granted, cycles, overruns, the load average.

Usage: ``python bench/canopen.py [--seconds 60] [--only idle|busy]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# this file is named like the ``canopen`` library: its folder must not shadow it (here, and in the
# loop processes, which are spawned with this sys.path)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

OPERATOR, VIEWER = "bench-operator-token", "bench-viewer-token"
OP = {"Authorization": f"Bearer {OPERATOR}"}


def served_run(seconds: float, busy: bool, watchdog_cycles: int | None = None) -> dict:
    """One served experiment of ``seconds``; its end reason and the driver's statistics."""
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            stats = Path(tmp) / "stats.json"
            loop = {} if watchdog_cycles is None else {"watchdog_cycles": watchdog_cycles}
            settings = Settings(data_dir=Path(tmp), operator_token=OPERATOR, viewer_token=VIEWER,
                                record_sessions=False, loop=loop)
            with TestClient(create_app(settings)) as client:
                r = client.post("/api/experiments", headers=OP, json={
                    "rig": "flexarm-default", "driver": "canopen", "controller": "pd",
                    "driver_options": {"emulator": {"seed": 1, "stats_file": str(stats)}}})
                r.raise_for_status()
                eid = r.json()["id"]
                manager = client.app.state.manager
                exp = manager.get(eid)
                t0 = time.monotonic()
                while exp.running and time.monotonic() - t0 < seconds:
                    time.sleep(0.5)   # the run's length is the measurement: nothing here waits for an event
                ran = time.monotonic() - t0
                loop_stats = exp.loop_stats()
                if exp.running:
                    client.post(f"/api/experiments/{eid}/stop", headers=OP).raise_for_status()
                summary = client.get(f"/api/experiments/{eid}", headers=OP).json()
            out = json.loads(stats.read_text()) if stats.exists() else {}
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    out.update(end_reason=summary["end_reason"], end_detail=summary["end_detail"], seconds_run=round(ran, 1),
               timeouts=int(summary["end_reason"] == "driver-timeout"), scheduler=loop_stats.get("scheduler"),
               overruns=loop_stats.get("overruns"), load_average=os.getloadavg()[0])
    return out


KEYS = ("sync_p50_us", "sync_p99_us", "sync_p999_us", "sync_max_us", "stale_fraction", "late_frames",
        "lost_frames", "timeouts")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--only", choices=("idle", "busy"))
    ap.add_argument("--watchdog-cycles", type=int, help="loop.watchdog_cycles (default: the server's loop.watchdog_ms)")
    args = ap.parse_args(argv)
    result: dict = {"seconds": args.seconds}
    for busy in (False, True):
        if args.only and args.only != ("busy" if busy else "idle"):
            continue
        run = served_run(args.seconds, busy, args.watchdog_cycles)
        sfx = "_busy" if busy else ""
        for k, v in run.items():
            result[k + sfx] = v
    ordered = {k + s: result[k + s] for s in ("", "_busy") for k in KEYS if k + s in result}
    ordered.update({k: v for k, v in result.items() if k not in ordered})
    print(json.dumps(ordered, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
