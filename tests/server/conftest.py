"""Shared fixtures of the server tests (helpers live in srvhelp.py)."""

from __future__ import annotations

import itertools
import os

import pytest

from srvhelp import controllers, make_settings

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    """A fresh python-can virtual channel per test."""
    return f"armlab-srv-{os.getpid()}-{next(_channels)}"


@pytest.fixture(scope="session")
def client(tmp_path_factory):
    """One app (sim rigs, no recording) shared by the server tests; the lifespan runs.

    Tests leave it as they found it: nothing running, the E-stop released."""
    from fastapi.testclient import TestClient

    from server.app import create_app

    app = create_app(make_settings(tmp_path_factory.mktemp("data")), controllers=controllers())
    with TestClient(app) as c:
        yield c
