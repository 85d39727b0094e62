"""Keep one CPU core busy, as a browser, an analysis or a video call would on the lab PC.

Usage::

    python tests/tools/busy.py [--seconds S] [--duty D]

Spins a pure-Python loop (one process, one core) for ``S`` seconds (default:
until killed) at duty cycle ``D`` (default 1.0: always runnable). Runs at the
default nice level, so it competes with the tests on equal terms. It stops by
itself after ``--seconds`` and when its parent (the shell that started it)
goes away, so a forgotten one cannot outlive a CI run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until killed)")
    ap.add_argument("--duty", type=float, default=1.0, help="fraction of each 10 ms slice spent spinning, 0..1")
    a = ap.parse_args(argv)
    if not 0.0 < a.duty <= 1.0:
        ap.error(f"--duty = {a.duty}: must be in (0, 1]")
    parent = os.getppid()
    end = time.monotonic() + a.seconds if a.seconds is not None else float("inf")
    x = 0
    while (now := time.monotonic()) < end:
        if os.getppid() != parent:   # orphaned: the caller is gone
            return 0
        slice_end = now + 0.010 * a.duty
        while time.monotonic() < slice_end:
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF
        if a.duty < 1.0:
            time.sleep(0.010 * (1.0 - a.duty))
    return 0


if __name__ == "__main__":
    sys.exit(main())
