"""Shared fixtures; helpers live in tests/helpers.py."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from tests.helpers import ProcessGroup

os.environ.setdefault("MAVLINK20", "1")


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Start processes with processes.start([...]) / processes.swarmctl(...); all stop at teardown."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.stop_all()
