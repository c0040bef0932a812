"""Shared fixtures; helpers live in tests/helpers.py."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import settings

from tests.helpers import ProcessGroup

# Set before any test module imports numpy or pymavlink (children inherit them):
# one BLAS thread is several times faster on 2 shared cores; MAVLink 2 for pymavlink clients.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MAVLINK20", "1")

# CI is a landing gate: the same hypothesis examples on every run (a counterexample found by
# chance on a fresh clone would block a landing unrelated to it). Locally the examples vary
# and hypothesis keeps every failure it finds in .hypothesis/ (two were found that way).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Start processes with processes.start([...]) or .swarmctl(...); all stop at teardown."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.stop_all()
