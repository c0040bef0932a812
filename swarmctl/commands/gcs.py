"""`swarmctl gcs CONFIG --run-dir DIR [--design FILE] [--mission FILE | --mode NAME]`: the ground
station process (normally started by `swarmctl run`; run it by hand for multi-host deployments)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="swarm config (YAML, docs/runtime.md)")
    parser.add_argument("--run-dir", required=True, help="where the GCS writes its records")
    parser.add_argument("--design", help="design JSON (default: compute it from the formation)")
    parser.add_argument("--mission", help="mission YAML (default: the config's mission)")
    parser.add_argument("--mode", help="no mission: take off, fly this mode, land")
    parser.add_argument("--duration", type=float, help="with --mode: seconds before landing")
    parser.add_argument("--listen", action="append", default=[],
                        help="Zenoh endpoint the GCS listens on (the run's hub), repeatable")
    parser.add_argument("--connect", action="append", default=[],
                        help="Zenoh endpoint to connect to (a router), repeatable")
    parser.add_argument("--bus-mode", choices=("peer", "router", "client"), default=None,
                        help="peer hub (default with --listen), router, or client of a router")
    parser.add_argument("--credentials", metavar="FILE",
                        help="its Zenoh credential file (identity gcs, docs/security.md); "
                             "without: no authentication")


def run(args: argparse.Namespace) -> int:
    from swarmctl.config.swarm import default_mission, load_mission, load_swarm
    from swarmctl.gcs import GcsOptions, GroundStation
    from swarmctl.launch import check_mission, compute_design
    from swarmctl.modes import ModeBook, flown_h
    from swarmctl.runrecord import RunLayout

    config = load_swarm(args.config)
    design = read_design(Path(args.design)) if args.design else compute_design(config.formation)
    if args.mode or not (args.mission or config.mission):
        mission = default_mission(args.mode, args.duration,
                                  takeoff_timeout=60.0 + 1.0 * design.n)
        source = f"--mode {args.mode}"
    else:
        path = Path(args.mission) if args.mission else config.mission
        mission, source = load_mission(path), str(path)
    check_mission(mission, ModeBook(design, config.kappa, h=flown_h(config, design)), source)
    listen = tuple(args.listen) or ((config.bus.hub,) if config.bus.hub else ())
    connect = tuple(args.connect) or config.bus.connect
    mode = args.bus_mode or ("client" if config.bus.mode == "client" and connect else "peer")
    if mode == "client":
        listen = ()  # a client cannot listen; it reaches everyone through its router
    n = design.n
    # Silence before an airborne agent counts as lost: 3 s, longer for big swarms on one host.
    lost_after = max(3.0, 6.0 / config.control.status_hz, 0.1 * n)
    options = GcsOptions(run_dir=Path(args.run_dir), listen=listen, connect=connect,
                         bus_mode=mode, lost_after=lost_after,
                         credentials=Path(args.credentials) if args.credentials else None)
    gcs = GroundStation(config, design, mission, options)
    return gcs.run(ready_file=RunLayout(Path(args.run_dir)).gcs_ready)


def read_design(path: Path):
    """The design document in `path` (a run's design.json, or `swarmctl design --json`)."""
    from swarmctl.formation.document import Design
    from swarmctl.gcs import GcsError

    fix = "give the design.json of a run, or write one with `swarmctl design FORMATION -o FILE`"
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise GcsError(f"{path}: cannot read the design ({exc.strerror or exc}); {fix}") from None
    except ValueError as exc:
        raise GcsError(f"{path}: not a JSON design document ({exc}); {fix}") from None
    return Design.from_json(raw, where=str(path))
