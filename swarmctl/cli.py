"""`swarmctl` command line: argument parsing only; each command lives in swarmctl/commands/.

Commands are imported lazily so that `swarmctl agent` does not pay for matplotlib or cvxpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Each module defines `configure(parser)` and `run(args) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("swarmctl.commands.design", "design stress weights, motions and gain"),
    "simulate": ("swarmctl.commands.simulate", "offline closed-loop simulation of a mode"),
    "figures": ("swarmctl.commands.figures", "reproduce the paper's figures (and a 3D one)"),
    "sim": ("swarmctl.commands.sim", "run the MAVLink multicopter emulator"),
    "agent": ("swarmctl.commands.agent", "run one formation agent process"),
    "pod": ("swarmctl.commands.pod", "run several agents in one process (big simulations)"),
    "gcs": ("swarmctl.commands.gcs", "run the ground station process"),
    "router": ("swarmctl.commands.router", "run the swarm's Zenoh router process"),
    "run": ("swarmctl.commands.run", "launch emulator, GCS and agents of a swarm"),
    "prepare": ("swarmctl.commands.prepare", "one bundle per host of a multi-host swarm"),
    "demo": ("swarmctl.commands.demo", "fly the paper's 8-agent demo mission and plot it"),
    "mode": ("swarmctl.commands.mode", "ask the ground station to switch the swarm's mode"),
    "status": ("swarmctl.commands.status", "live table of the running swarm"),
    "land": ("swarmctl.commands.land", "land every vehicle of the running swarm"),
    "plot": ("swarmctl.commands.plot", "regenerate the plots of a run directory"),
    "bench": ("swarmctl.commands.bench", "benchmarks: design, simulate, sim, swarm, all"),
    "soak": ("swarmctl.commands.soak", "rounds of a real swarm with one random fault each"),
    "certs": ("swarmctl.commands.certs", "TLS certificates of the swarm: CA, per identity/host"),
}


def _user_errors() -> tuple[type[BaseException], ...]:
    from swarmctl.errors import SwarmctlError
    from swarmctl.schema import SchemaError  # a settings object built from options

    errors: list[type[BaseException]] = [SwarmctlError, SchemaError]
    try:
        from sim.errors import SimError

        errors.append(SimError)
    except ImportError:
        pass
    return tuple(errors)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:  # only import the command being run
            importlib.import_module(module_name).configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        command = None
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args) or 0)
    except _user_errors() as exc:
        print(f"swarmctl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
