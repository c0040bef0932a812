"""`swarmctl prepare CONFIG --hosts hosts.yaml --out DIR`: one bundle directory per host of a
multi-host deployment (docs/multihost.md)."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="swarm config (YAML, docs/runtime.md)")
    parser.add_argument("--hosts", required=True,
                        help="hosts file: the ground PC and each companion's agents "
                             "(docs/multihost.md)")
    parser.add_argument("--out", required=True, help="new folder for the bundles")
    parser.add_argument("--mission", help="mission YAML (default: the config's mission)")
    parser.add_argument("--insecure", action="store_true",
                        help="no authentication nor access control on the bus (as "
                             "`security: {enabled: false}`)")


def run(args: argparse.Namespace) -> int:
    from swarmctl.deploy import describe, prepare_bundles

    bundles = prepare_bundles(args.config, args.hosts, args.out, mission_path=args.mission,
                              insecure=args.insecure)
    print(describe(bundles))
    return 0
