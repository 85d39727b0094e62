"""Shared fixtures of the driver tests."""

from __future__ import annotations

import itertools
import os

import pytest

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    """A fresh python-can virtual channel per test (virtual buses are shared per process)."""
    return f"armlab-test-{os.getpid()}-{next(_channels)}"
