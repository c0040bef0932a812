"""`swarmctl agent SETTINGS.json`: run one formation agent process (see docs/agent.md)."""

from __future__ import annotations

import argparse
from dataclasses import replace


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("settings", help="agent settings JSON (from `swarmctl run` or by hand)")
    parser.add_argument("--run-dir", help="directory for agent-<id>.log/.csv (overrides run_dir)")
    parser.add_argument("--vehicle-url", help="MAVLink URL of the vehicle (overrides vehicle.url)")
    parser.add_argument("--check", action="store_true",
                        help="validate the settings file, print a summary and exit")


def run(args: argparse.Namespace) -> int:
    from swarmctl.agent.settings import load_settings

    settings = load_settings(args.settings, run_dir=args.run_dir)
    if args.vehicle_url:
        from swarmctl.link.config import VehicleConfig

        settings = replace(settings, vehicle=VehicleConfig.from_dict(
            {**settings.vehicle.to_dict(), "url": args.vehicle_url}, settings.id))
    if args.check:
        row = settings.row
        print(f"agent {row.id} of swarm {settings.swarm!r}: {settings.dimension}D, neighbours "
              f"{list(row.neighbours)}, period {settings.control_period:g} s, vehicle "
              f"{settings.vehicle.url} ({settings.vehicle.flavour}), bus {settings.bus.mode} "
              f"connect={list(settings.bus.connect)}")
        return 0
    from swarmctl.agent.runtime import run_agent

    return run_agent(settings)
