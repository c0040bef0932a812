"""Shared fixtures; helpers live in tests/helpers.py."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from tests.helpers import ProcessGroup

# Set before any test module imports numpy or pymavlink (children inherit them):
# one BLAS thread is several times faster on 2 shared cores; MAVLink 2 for pymavlink clients.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MAVLINK20", "1")


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Start processes with processes.start([...]) or .swarmctl(...); all stop at teardown."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.stop_all()
