"""`swarmctl plot RUN_DIR`: regenerate the plots and the summary of a run directory."""

from __future__ import annotations

import argparse
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", help="a run directory written by `swarmctl run` / `demo`")


def run(args: argparse.Namespace) -> int:
    from swarmctl.runplots import load_run, report

    load_run(Path(args.run_dir))  # raises a RunDirError with the reason
    text = report(Path(args.run_dir))
    print(text)
    return 0 if not text.startswith("no plots") else 2
