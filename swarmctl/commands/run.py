"""`swarmctl run CONFIG [--mission FILE | --mode NAME] [--duration S] [--run-dir DIR]`: start the
emulator, the ground station and one process per agent, supervise them, land and stop everything
at the end (mission complete, --duration, Ctrl-C or SIGTERM)."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="swarm config YAML (e.g. configs/demo8.yaml)")
    parser.add_argument("--mission", help="mission YAML (default: the config's `mission`)")
    parser.add_argument("--mode", help="no mission: take off, fly this mode, land after --duration")
    parser.add_argument("--duration", type=float,
                        help="seconds: with --mode, how long to fly it; with a mission, a cap")
    parser.add_argument("--run-dir", help="run directory (default runs/<UTC stamp>-<swarm>)")
    parser.add_argument("--no-plots", action="store_true", help="do not write plots at the end")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--realtime", choices=("auto", "on", "off"), default="auto",
                        help="agents under real-time round-robin scheduling once airborne "
                             "(auto: from 50 agents, when the host allows it; docs/runtime.md)")
    parser.add_argument("--insecure", action="store_true",
                        help="no authentication nor access control on the bus: anyone who "
                             "reaches it commands the swarm (as `security: {enabled: false}`; "
                             "docs/security.md)")
    parser.add_argument("--no-avoid", dest="avoid", action="store_false", default=None,
                        help="fly without collision avoidance (the config's safety.avoid), "
                             "e.g. to compare")


def run(args: argparse.Namespace) -> int:
    from swarmctl.launch import Launch, prepare

    if args.duration is not None and not args.duration > 0:
        from swarmctl.errors import SwarmctlError

        raise SwarmctlError(f"--duration {args.duration:g} must be > 0 seconds")
    plan = prepare(args.config, mission_path=args.mission, mode=args.mode,
                   duration=args.duration, run_dir=args.run_dir, realtime=args.realtime,
                   insecure=args.insecure, avoid=args.avoid)
    code = Launch(plan, quiet=args.quiet).run()
    if not args.no_plots:
        from swarmctl.runplots import report

        print(report(plan.run_dir))
    return code
