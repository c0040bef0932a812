"""`swarmctl land`: land every vehicle of the running swarm (through the GCS; directly if the
GCS does not answer and this caller may command the agents)."""

from __future__ import annotations

import argparse

from swarmctl.commands._target import add_target_options, open_client


def configure(parser: argparse.ArgumentParser) -> None:
    add_target_options(parser)


def run(args: argparse.Namespace) -> int:
    """Ask the GCS, and tell every agent directly too when allowed (LAND is idempotent): a GCS
    that answers but cannot reach the agents, or none at all, must not leave them flying.

    On a secured bus only the ground station's identity commands the agents (docs/security.md):
    the direct LAND goes out as the GCS when the caller can read the run's GCS credential (the
    run's owner on its host); an operator elsewhere relies on the GCS, which the launcher
    restarts when it crashes, and on the agents' own failsafe."""
    client = open_client(args)
    try:
        ok = client.request_land()
        direct = client.broadcast_land()
    finally:
        client.close()
    if ok:
        print("ok: the ground station is landing every agent"
              + (" (LAND also sent to every agent directly)" if direct else ""))
        return 0
    if direct:
        print("the ground station did not answer: sent LAND to every agent directly")
        return 0
    if client.command_error:
        print(f"NOT LANDED: the ground station did not answer within {args.timeout:g} s, and the "
              f"direct LAND could not go out: {client.command_error}")
        return 1
    print(f"NOT LANDED: the ground station did not answer within {args.timeout:g} s, and this "
          "identity may not command the agents directly (only the ground station may). The "
          "launcher restarts a crashed ground station: retry, e.g. with --timeout 30; without "
          "one the agents hold after failsafe.gcs_lost_after and land by themselves after "
          "failsafe.gcs_land_after. On the swarm's host, as its user, `swarmctl land --run DIR` "
          "sends LAND directly.")
    return 1
