"""Shared fixtures of the driver tests."""

from __future__ import annotations

import importlib
import itertools
import os

import pytest

_channels = itertools.count()


def need(module: str, install: str):
    """Import ``module`` or skip with what to install (fail instead when CI=true)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        msg = f"{module} is not installed: pip install {install}"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)


@pytest.fixture
def channel() -> str:
    """A fresh python-can virtual channel per test (virtual buses are shared per process)."""
    return f"armlab-test-{os.getpid()}-{next(_channels)}"
