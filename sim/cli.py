"""Command line of the emulator: `python -m sim ...` and `swarmctl sim ...` share configure/run."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sim.errors import SimError


def _die(text: str) -> tuple[int, float]:
    try:
        sysid, at = text.split("@")
        return int(sysid), float(at)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--die {text!r}: expected SYSID@SECONDS, e.g. 3@20") from None


def _rate(text: str) -> tuple[str, float]:
    try:
        name, hz = text.split("=")
        return name.upper(), float(hz)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--rate {text!r}: expected MESSAGE=HZ, e.g. LOCAL_POSITION_NED=50") from None


def _triple(text: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(x) for x in text.split(","))
        return a, b, c
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three numbers A,B,C") from None


def configure(parser: argparse.ArgumentParser) -> None:
    """Every option of the emulator (flags override the --config file)."""
    parser.add_argument("--vehicles", "-n", type=int, help="number of vehicles (sysids 1..N)")
    parser.add_argument("--flavour", "--flavor", choices=["ardupilot", "px4"],
                        help="autopilot behaviour (default ardupilot)")
    parser.add_argument("--config", help="YAML or JSON file with per-vehicle settings")
    parser.add_argument("--run-dir", help="where truth.csv, setpoints.csv, events.csv, "
                        "sim-ready.json (and tlogs) go (default runs/<UTC time>-sim)")
    parser.add_argument("--state-dir", help="where each vehicle keeps its parameters between "
                        "runs (default <run-dir>/sim-state)")
    parser.add_argument("--base-port", type=int, help="vehicle i sends to its client at "
                        "BASE+i (default 14540)")
    parser.add_argument("--gcs-port", type=int, help="every vehicle also sends to a GCS here "
                        "(default 14550, 0 = no GCS link)")
    parser.add_argument("--local-base", type=int, help="vehicle i binds its offboard socket at "
                        "LOCAL+i (default 14580, 0 = any free port)")
    parser.add_argument("--gcs-local-base", type=int, help="vehicle i binds its GCS socket at "
                        "BASE+i (default 18570, 0 = any free port)")
    parser.add_argument("--control-port", type=int, help="UDP control channel (default 0 = any)")
    parser.add_argument("--origin", type=_triple, metavar="LAT,LON,ALT", help="shared origin")
    parser.add_argument("--spacing", type=float, help="default homes: east = SPACING*(i-1) m")
    parser.add_argument("--tick-rate", type=float, help="physics/scheduler rate Hz (default 100)")
    parser.add_argument("--truth-rate", type=float, help="truth.csv rate Hz (default 20)")
    parser.add_argument("--rate", type=_rate, action="append", metavar="MSG=HZ",
                        help="offboard-link rate of a message for every vehicle (repeatable)")
    parser.add_argument("--tlog", action="store_true", default=None,
                        help="write vehicle-<sysid>.tlog (readable by mavlogdump.py)")
    parser.add_argument("--loss", type=float, help="packet loss probability each way, all vehicles")
    parser.add_argument("--latency", type=float, help="one-way latency s, all vehicles")
    parser.add_argument("--jitter", type=float, help="extra uniform 0..JITTER s latency")
    parser.add_argument("--noise", type=float, help="reported position noise m (1 sigma)")
    parser.add_argument("--wind", type=_triple, metavar="E,N,U", help="constant wind drift m/s")
    parser.add_argument("--die", type=_die, action="append", metavar="SYSID@T",
                        help="vehicle SYSID stops answering T s after start (repeatable)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--process-per-vehicle", action="store_true",
                        help="run each vehicle in its own process (same ports and records)")
    parser.add_argument("--only", type=int, metavar="SYSID",
                        help="run just this vehicle of the layout (used by --process-per-vehicle)")


def build_config(args: argparse.Namespace):
    from sim.config import build, load_file

    data, source = {}, "<command line>"
    if args.config:
        data, source = load_file(args.config), str(args.config)
    faults = {}
    if args.loss is not None:
        faults["loss_in"] = faults["loss_out"] = args.loss
    for key, value in (("latency", args.latency), ("jitter", args.jitter),
                       ("position_noise", args.noise)):
        if value is not None:
            faults[key] = value
    if args.wind is not None:
        faults["wind"] = list(args.wind)
    overrides = {
        "vehicles": args.vehicles, "flavour": args.flavour, "base_port": args.base_port,
        "gcs_port": args.gcs_port, "local_base": args.local_base,
        "gcs_local_base": args.gcs_local_base, "control_port": args.control_port,
        "spacing": args.spacing, "tick_rate": args.tick_rate, "truth_rate": args.truth_rate,
        "tlog": args.tlog, "faults": faults or None, "state_dir": args.state_dir,
        "rates": dict(args.rate) if args.rate else None, "die": args.die,
        "origin": dict(zip(("lat", "lon", "alt"), args.origin, strict=True)) if args.origin
        else None,
    }
    cfg = build(data, overrides, source)
    if args.only is not None:
        from sim.config import only

        cfg = only(cfg, args.only)
    return cfg


def run(args: argparse.Namespace) -> int:
    from sim.server import Emulator

    cfg = build_config(args)
    if args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        run_dir = Path("runs") / (time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-sim")
    if args.process_per_vehicle:
        from sim.multiprocess import Supervisor

        supervisor = Supervisor(cfg, run_dir)
        supervisor.start()
        try:
            supervisor.announce()
            supervisor.run(args.duration)
        finally:
            supervisor.close()
        return 0
    emulator = Emulator(cfg, run_dir)
    emulator.bind()
    emulator.install_signals()
    try:
        emulator.announce()
        emulator.run(args.duration)
    finally:
        emulator.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim", description=__doc__.splitlines()[0])
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except SimError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
