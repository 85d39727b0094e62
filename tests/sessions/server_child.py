"""The real lab server (``server.app.create_app`` under uvicorn) for the crash test.

    python server_child.py PORT DATA_DIR DATABASE_URL

DATABASE_URL '' means SQLite in DATA_DIR. Tokens come from the environment
(``ARMLAB_OPERATOR_TOKEN``, ``ARMLAB_VIEWER_TOKEN``). The controllers are the
real package once ``controllers.registry`` exists, else a zero-torque
stand-in (:mod:`zeroctl`): what is under test is the recording, not control.
"""

from __future__ import annotations

import importlib.util
import sys

import uvicorn

from server.app import create_app
from server.settings import Settings


def main() -> None:
    port, data_dir, url = int(sys.argv[1]), sys.argv[2], sys.argv[3] or None
    if importlib.util.find_spec("controllers.registry") is not None:
        import controllers as ctl
    else:
        import zeroctl as ctl
    settings = Settings(host="127.0.0.1", port=port, data_dir=data_dir, database_url=url, record_sessions=True)
    uvicorn.run(create_app(settings, controllers=ctl, warm_loop=False), host="127.0.0.1", port=port,
                log_level="warning")


if __name__ == "__main__":
    main()
