"""Start-up and CLI failures are one line on stderr (what failed, the value, what to do), through
the real ``armlab`` command in a subprocess; the traceback only with ``--debug``."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OPERATOR, VIEWER = "operator-token-cli-errors", "viewer-token-cli-errors"


def env(tmp_path, **extra) -> dict:
    e = {k: v for k, v in os.environ.items() if not k.startswith("ARMLAB_")}
    e.update(PYTHONPATH=os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")]).rstrip(os.pathsep),
             ARMLAB_DATA_DIR=str(tmp_path / "var"), ARMLAB_VISER_PORT="0",
             ARMLAB_OPERATOR_TOKEN=OPERATOR, ARMLAB_VIEWER_TOKEN=VIEWER)
    e.update(extra)
    return e


def armlab(tmp_path, *argv, timeout=240, **extra) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "armlab", *argv], capture_output=True, text=True,
                          timeout=timeout, env=env(tmp_path, **extra), cwd=tmp_path)


def one_error_line(p: subprocess.CompletedProcess, command: str, *words: str, status: int = 2) -> str:
    assert p.returncode == status, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if f"armlab {command}: error: " in ln]
    assert len(errors) == 1, p.stderr
    for w in words:
        assert w in errors[0], (w, errors[0])
    return errors[0]


@pytest.mark.parametrize("url,words", [
    ("nonsense", ["ARMLAB_DATABASE_URL = 'nonsense'", "not a usable SQLAlchemy URL", "postgresql+psycopg://"]),
    ("foo://x/y", ["'foo://x/y'", "Can't load plugin", "leave it unset"]),
])
def test_a_bad_database_url(tmp_path, url, words):
    one_error_line(armlab(tmp_path, "sessions", "list", ARMLAB_DATABASE_URL=url), "sessions", *words)
    one_error_line(armlab(tmp_path, "serve", "--port", "0", ARMLAB_DATABASE_URL=url), "serve", *words)


def test_an_unreachable_database_hides_the_password(tmp_path):
    url = "postgresql+psycopg://someone:hunter2@127.0.0.1:1/armlab"
    line = one_error_line(armlab(tmp_path, "sessions", "list", ARMLAB_DATABASE_URL=url), "sessions",
                          "cannot open the session store", "127.0.0.1", "check that the database is running")
    assert "hunter2" not in line


def test_a_failed_start_up_is_one_line_and_the_traceback_comes_with_debug(tmp_path):
    # a data folder that cannot be created (its parent is a file): the lifespan's SQLite store fails.
    # (An unreachable database is no start-up failure: the server runs without it, see the next test.)
    (tmp_path / "a-file").write_text("")
    data_dir = str(tmp_path / "a-file" / "var")
    p = armlab(tmp_path, "serve", "--port", "0", ARMLAB_DATA_DIR=data_dir)
    one_error_line(p, "serve", "the server did not start", "NotADirectoryError", data_dir, "ARMLAB_DATA_DIR",
                   "--debug", status=1)
    p = armlab(tmp_path, "serve", "--port", "0", "--debug", ARMLAB_DATA_DIR=data_dir)
    assert p.returncode == 1 and "Traceback (most recent call last)" in p.stderr


def test_serve_with_an_unreachable_database_starts_and_reports_the_store_unavailable(tmp_path):
    """Nothing listens on 127.0.0.1:1: ``serve`` starts anyway, /api/status says why the store is not ok
    (without the password) and the session routes answer 503."""
    import json
    import queue
    import threading
    import urllib.error

    port = _free_port()
    url = "postgresql+psycopg://someone:hunter2@127.0.0.1:1/armlab"
    proc = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port)],
                            env=env(tmp_path, ARMLAB_DATABASE_URL=url), cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [got.put(ln) for ln in proc.stdout], daemon=True).start()
    lines: list[str] = []
    auth = {"Authorization": f"Bearer {VIEWER}"}
    try:
        while not any("Application startup complete" in ln for ln in lines):   # events, each within 240 s
            assert proc.poll() is None or not got.empty(), "".join(lines)
            lines.append(got.get(timeout=240))
        req = urllib.request.Request(f"http://127.0.0.1:{port}/api/status", headers=auth)
        with urllib.request.urlopen(req, timeout=60) as r:
            store = json.load(r)["store"]
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{port}/api/sessions", headers=auth),
                                   timeout=60)
        assert refused.value.code == 503
        detail = json.load(refused.value)["detail"]
    finally:   # a clean shutdown also ends the warm loop process; killed if it does not come
        proc.terminate()
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=60)
    assert store["ok"] is False and store["backend"] == "postgresql", store
    assert store["reason"].startswith("cannot connect:") and "127.0.0.1" in store["reason"], store
    assert "the session store is unavailable" in detail, detail
    for text in (json.dumps(store), detail, "".join(lines)):
        assert "hunter2" not in text


@pytest.mark.parametrize("argv,words", [
    (["--interface", "socketcan", "--channel", "armlab-nope-13"], ["--channel 'armlab-nope-13'", "cannot open the CAN bus"]),
    (["--interface", "bogus"], ["--interface 'bogus'", "not a python-can interface", "socketcan"]),
])
def test_emulate_can_on_an_unusable_interface(tmp_path, argv, words):
    p = armlab(tmp_path, "emulate-can", "--rig", "flexarm-default", "--duration", "1", *argv)
    one_error_line(p, "emulate-can", *words)


def test_importing_an_unbounded_file_stops_at_the_limit(tmp_path):
    p = armlab(tmp_path, "sessions", "import", "--rig", "flexarm-default", "--data", "/dev/zero")
    one_error_line(p, "sessions", "/dev/zero", "larger than the import limit of 256 MiB", "split")
    p = armlab(tmp_path, "sessions", "import", "--rig", "/dev/zero", "--data", "/dev/null")
    one_error_line(p, "sessions", "/dev/zero", "import limit")


def test_an_unknown_rig(tmp_path):
    one_error_line(armlab(tmp_path, "modes", "--rig", "no-such-rig"), "modes", "'no-such-rig'", "built-in")
    one_error_line(armlab(tmp_path, "emulate-can", "--rig", "no-such-rig"), "emulate-can", "'no-such-rig'")
    p = armlab(tmp_path, "serve", "--port", "0", ARMLAB_RIG_FILES='["no-such-rig.toml"]')
    one_error_line(p, "serve", "'no-such-rig.toml'", "ARMLAB_RIG_FILES")


def test_a_bad_port(tmp_path):
    one_error_line(armlab(tmp_path, "serve", "--port", "99999"), "serve", "--port = 99999", "65535")
    one_error_line(armlab(tmp_path, "serve", ARMLAB_PORT="http"), "serve", "ARMLAB_PORT = 'http'", "integer")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        one_error_line(armlab(tmp_path, "serve", "--port", str(port)), "serve", f"127.0.0.1:{port}",
                       "choose another --port")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_real_access_log_redacts_tokens(tmp_path):
    """A real `armlab serve`: URLs an old client sends with ?token= are logged with token=***."""
    import queue
    import threading

    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "armlab", "serve", "--port", str(port)], env=env(tmp_path),
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [got.put(ln) for ln in proc.stdout], daemon=True).start()
    lines: list[str] = []

    def until(pred) -> None:   # wait for log lines (events), each within a minute
        while not pred():
            lines.append(got.get(timeout=240))

    try:
        until(lambda: any("Application startup complete" in ln for ln in lines))
        for q in (f"token={OPERATOR}", f"x=1&token={VIEWER}"):
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health?{q}", timeout=60) as r:
                assert r.status == 200
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{port}/ws/telemetry?experiment=none&token={VIEWER}", open_timeout=60) as ws:
            ws.recv(timeout=60)   # the error message for the unknown experiment: the handshake was logged
        until(lambda: sum("/api/health" in ln for ln in lines) >= 2 and any("WebSocket /ws" in ln for ln in lines))
    finally:
        proc.terminate()
        proc.wait(timeout=120)
    text = "".join(lines)
    logged = [ln for ln in text.splitlines() if "/api/health" in ln or "WebSocket /ws" in ln]
    assert len(logged) >= 3, text
    for ln in logged:
        assert OPERATOR not in ln and VIEWER not in ln and "token=***" in ln, ln
    banner = [ln for ln in text.splitlines() if OPERATOR in ln or VIEWER in ln]
    assert all("/?token=" in ln and "http://" in ln for ln in banner), banner   # only the start-up URLs
