"""`swarmctl demo`: the paper's 8-agent swarm (configs/paper8.yaml, K route) takes off from
scattered positions, converges to the shape, then consensus -> escort -> coverage (size limit)
-> hold -> land (configs/missions/demo.yaml), in under two minutes; then plots and a summary."""

from __future__ import annotations

import argparse
from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=str(CONFIGS / "demo8.yaml"), help="swarm config")
    parser.add_argument("--mission", default=None, help="mission (default: the config's)")
    parser.add_argument("--run-dir", help="run directory (default runs/<UTC stamp>-demo8)")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    from swarmctl.launch import Launch, prepare
    from swarmctl.runplots import report

    plan = prepare(args.config, mission_path=args.mission, run_dir=args.run_dir,
                   duration=150.0)
    code = Launch(plan, quiet=args.quiet).run()
    print(report(plan.run_dir))
    return code
