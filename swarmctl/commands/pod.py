"""`swarmctl pod SETTINGS.json [SETTINGS.json ...]`: run several agents in one process, on one
shared control loop (opt-in for big simulations; see swarmctl/agent/pod.py, docs/agent.md)."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("settings", nargs="+",
                        help="one agent settings JSON per member (from `swarmctl run --pod K` "
                             "or by hand)")
    parser.add_argument("--run-dir", help="directory for agent-<id>.log/.csv (overrides each "
                                          "file's run_dir)")
    parser.add_argument("--check", action="store_true",
                        help="validate the settings files, print a summary and exit")


def run(args: argparse.Namespace) -> int:
    from swarmctl.agent.pod import check_pod, run_pod
    from swarmctl.agent.settings import load_settings

    members = [load_settings(path, run_dir=args.run_dir) for path in args.settings]
    check_pod(members)
    if args.check:
        first = members[0]
        print(f"pod of {len(members)} agents {[s.id for s in members]} of swarm "
              f"{first.swarm!r}: period {first.control_period:g} s, vehicles "
              + ", ".join(s.vehicle.url for s in members))
        return 0
    return run_pod(members)
