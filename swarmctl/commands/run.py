"""`swarmctl run CONFIG [--mission FILE | --mode NAME] [--duration S] [--run-dir DIR]`: start the
emulator, the ground station and one process per agent, supervise them, land and stop everything
at the end (mission complete, --duration, Ctrl-C or SIGTERM)."""

from __future__ import annotations

import argparse
from typing import Any

FAULT_KEYS = {"loss": ("loss_in", "loss_out"), "loss_in": ("loss_in",),
              "loss_out": ("loss_out",), "latency": ("latency",), "jitter": ("jitter",),
              "noise": ("position_noise",), "wind": ("wind",), "die_at": ("die_at",)}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="swarm config YAML (e.g. configs/demo8.yaml)")
    parser.add_argument("--mission", help="mission YAML (default: the config's `mission`)")
    parser.add_argument("--mode", help="no mission: take off, fly this mode, land after --duration")
    parser.add_argument("--duration", type=float,
                        help="seconds: with --mode, how long to fly it; with a mission, a cap")
    parser.add_argument("--run-dir", help="run directory (default runs/<UTC stamp>-<swarm>)")
    parser.add_argument("--no-plots", action="store_true", help="do not write plots at the end")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--fault", metavar="K=V,...",
                        help="faults the emulator injects on every vehicle, over the config's "
                             "vehicles.faults, e.g. loss=0.2,latency=0.05,jitter=0.02 (keys: "
                             "loss (each way), loss_in, loss_out, latency, jitter s, noise m, "
                             "wind=E:N:U m/s, die_at s)")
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
    parser.add_argument("--pod", type=int, metavar="K",
                        help="K agents per process on one shared control loop (the config's "
                             "control.agents_per_process; 1 = one process per agent, the "
                             "default, as on real drones): for big simulations on few cores")


def run(args: argparse.Namespace) -> int:
    from swarmctl.launch import Launch, prepare

    if args.duration is not None and not args.duration > 0:
        from swarmctl.errors import SwarmctlError

        raise SwarmctlError(f"--duration {args.duration:g} must be > 0 seconds")
    faults = parse_faults(args.fault) if args.fault else None
    plan = prepare(args.config, mission_path=args.mission, mode=args.mode,
                   duration=args.duration, run_dir=args.run_dir, realtime=args.realtime,
                   insecure=args.insecure, avoid=args.avoid, pod=args.pod)
    if faults:
        plan = with_faults(plan, faults)
    code = Launch(plan, quiet=args.quiet).run()
    if not args.no_plots:
        from swarmctl.runplots import report

        print(report(plan.run_dir))
    return code


def parse_faults(text: str) -> dict[str, Any]:
    """`loss=0.2,latency=0.05,wind=1:0:0` -> the emulator's fault fields (sim.config.Faults)."""
    from swarmctl.config import ConfigError

    out: dict[str, Any] = {}
    for item in (part.strip() for part in text.split(",") if part.strip()):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in FAULT_KEYS:
            from swarmctl.schema import suggest

            raise ConfigError("--fault", key or item, "not a fault" if sep else
                              "expected KEY=VALUE", suggest(key, list(FAULT_KEYS)) if sep else
                              "write e.g. --fault loss=0.2,latency=0.05")
        try:
            number: Any = ([float(x) for x in value.split(":")] if key == "wind"
                           else float(value))
        except ValueError:
            raise ConfigError("--fault", key, f"{value!r} is not a number",
                              "write e.g. loss=0.2 (wind=E:N:U)") from None
        for name in FAULT_KEYS[key]:
            out[name] = number
    return out


def with_faults(plan, faults: dict[str, Any]):
    """The plan with `faults` over its config's vehicles.faults (validated as the swarm config
    validates them), its emulator config written again."""
    import json
    from dataclasses import replace

    from sim.config import Faults
    from swarmctl.config import ConfigError
    from swarmctl.launch import sim_config, write_run_json
    from swarmctl.schema import load, to_dict

    v = plan.config.vehicles
    merged = load(Faults, {**to_dict(v.faults), **faults}, "--fault", error=ConfigError)
    plan = replace(plan, config=replace(plan.config, vehicles=replace(v, faults=merged)))
    plan.layout.sim_config.write_text(json.dumps(sim_config(plan), indent=1) + "\n")
    write_run_json(plan, {"faults": to_dict(merged)})
    return plan
