"""`swarmctl sim ...`: the MAVLink multicopter emulator (same options as `python -m sim`)."""

from __future__ import annotations

import argparse

from sim.cli import configure as _configure
from sim.cli import run as _run


def configure(parser: argparse.ArgumentParser) -> None:
    _configure(parser)


def run(args: argparse.Namespace) -> int:
    return _run(args)
