"""A process recording a simulated flexible arm at 1 kHz until it is killed (for the crash test).

    python crash_child.py URL DATA_DIR PROGRESS_FILE SEED

URL is a database URL or '' for SQLite in DATA_DIR. Prints the session id on
stdout, then runs a paced 1 kHz loop (sleep, then spin to each deadline):
read the plant (``plant.simulate.Stepper``), apply a chirp torque, append the
tick to a :class:`sessions.recorder.Recorder`, and store the number of ticks
appended so far in PROGRESS_FILE (a shared int64 the parent reads after the
kill). It stops by itself after 60 s so it can never be left behind.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from drivers import telemetry
from plant.excitation import excitation
from plant.rig import load_rig
from plant.simulate import Stepper
from sessions.recorder import Recorder
from sessions.store import SessionStore
from sessiondata import live_meta

RUN_LIMIT_S = 60.0


def inputs(rig, seed: int) -> np.ndarray:
    """The torque sequence the child applies (the parent regenerates it)."""
    return excitation(rig, "chirp", RUN_LIMIT_S, seed=seed)


def main() -> None:
    url, data_dir, progress_path, seed = sys.argv[1] or None, sys.argv[2], sys.argv[3], int(sys.argv[4])
    rig = load_rig("flexarm-default")
    names = telemetry.names(rig.kind)
    col = telemetry.index(rig.kind)
    U = inputs(rig, seed)
    stepper = Stepper(rig, rng=np.random.default_rng(seed))
    store = SessionStore.from_url(url, data_dir)
    sid = store.create_session(live_meta(rig))
    rec = Recorder(store, sid, names, rate_hz=rig.sampling.rate).start()
    progress = np.memmap(progress_path, dtype=np.int64, mode="r+", shape=(1,))
    row = np.full(len(names), np.nan)
    h = rig.sampling.period
    print(sid, flush=True)
    t0 = deadline = last = time.monotonic()
    for k in range(len(U)):
        start = time.monotonic()
        y = stepper.measure()
        row[col["t"]], row[col["cycle"]] = start - t0, k
        row[col["period"]], row[col["lateness"]] = (start - last) if k else h, start - deadline
        row[col["torque"]] = U[k]
        row[col["theta"]], row[col["theta_dot"]] = y[0], y[1]
        row[col["eps1"]:col["eps3"] + 1] = y[2:5]
        stepper.apply(U[k])
        rec.append(row)
        progress[0] = k + 1
        last = start
        deadline += h
        while (left := deadline - time.monotonic()) > 0:
            if left > 3e-4:
                time.sleep(left - 2e-4)
    rec.close("stopped")


if __name__ == "__main__":
    main()
