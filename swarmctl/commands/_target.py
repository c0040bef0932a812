"""Finding the running swarm for `swarmctl mode/status/land`: --run DIR, or --connect + --swarm,
or the newest running run directory under runs/. A run whose run.json still says `running` but
whose processes are gone (its launcher was killed) is reported as such, not as a bus error.

Identity (docs/security.md): the commands speak as the run's `operator`, whose credential file
run.json names (<run>/security/zenoh/operator.json); `--credentials FILE` gives it for a swarm
found by --connect (a remote one), or overrides it. Where the caller can also read the run's
GCS credential (the run's owner, on its host), `swarmctl land` may command the agents directly
when the GCS does not answer (gcs_client.py)."""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path

from swarmctl.errors import SwarmctlError


def add_target_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", help="run directory of the swarm (default: newest under runs/)")
    parser.add_argument("--connect", help="Zenoh endpoint of the swarm's hub/router")
    parser.add_argument("--swarm", help="swarm name (with --connect)")
    parser.add_argument("--timeout", type=float, default=3.0, help="reply timeout, s")
    parser.add_argument("--credentials", metavar="FILE",
                        help="the operator's Zenoh credential file (default: the one the run's "
                             "run.json names; needed with --connect to a secured swarm)")


@dataclass(frozen=True)
class Target:
    """The swarm a command talks to, and the credential files it speaks with (None: none)."""

    swarm: str
    connect: tuple[str, ...]
    operator: Path | None = None
    gcs: Path | None = None  # the run's GCS credential, for the direct LAND (if readable)


def resolve_target(args: argparse.Namespace) -> Target:
    """The swarm the command talks to, and as whom."""
    given = Path(args.credentials) if getattr(args, "credentials", None) else None
    if args.connect:
        if not args.swarm:
            raise SwarmctlError("--connect needs --swarm NAME (the `name:` of the swarm config)")
        return Target(args.swarm, (args.connect,), given)
    if args.run:
        run_json = Path(args.run) / "run.json"
        if not run_json.is_file():
            raise SwarmctlError(f"{run_json}: not found; give the run directory printed by "
                                "`swarmctl run` (it holds run.json)")
    else:
        candidates = sorted(Path("runs").glob("*/run.json"), key=lambda p: p.stat().st_mtime)
        running = [p for p in candidates if _state(p) == "running"]
        if not running:
            raise SwarmctlError("no running swarm found under runs/; start one with `swarmctl "
                                "run CONFIG`, or give --run DIR or --connect EP --swarm NAME")
        run_json = running[-1]
    info = json.loads(run_json.read_text())
    _check_alive(run_json, info)
    sec = info.get("security") or {}
    if not sec.get("enabled"):
        return Target(info["swarm"], (info["hub"],), given)
    operator = given or Path(sec["operator"])
    return Target(info["swarm"], (info["hub"],), operator, Path(sec["gcs"]))


def _alive(pid: object) -> bool:
    if not isinstance(pid, int):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _check_alive(run_json: Path, info: dict) -> None:
    """SwarmctlError when the run is over or nothing of it runs any more."""
    state = info.get("state")
    if state == "stopped":
        raise SwarmctlError(f"{run_json.parent}: this run has ended ({info.get('outcome')}: "
                            f"{info.get('reason', '')}); start a new one with `swarmctl run`")
    pids = info.get("pids", {})
    launcher = info.get("launcher_pid")
    living = sorted(name for name, pid in pids.items() if _alive(pid))
    if launcher is not None and not _alive(launcher) and not living:
        raise SwarmctlError(
            f"{run_json.parent}: run.json says {state!r}, but its launcher (pid {launcher}) and "
            "every process of the run are gone: nothing is flying under this run's control; "
            "see its logs/ and truth.csv")
    if launcher is not None and not _alive(launcher):
        print(f"note: the launcher of {run_json.parent} (pid {launcher}) is gone; still "
              f"running: {', '.join(living)}", flush=True)


def _state(path: Path) -> str:
    try:
        return json.loads(path.read_text()).get("state", "")
    except (OSError, json.JSONDecodeError):
        return ""


def open_client(args: argparse.Namespace):
    """A GcsClient as the run's operator (or without credentials on an open bus); a refusal
    says which file to pass."""
    from swarmctl.bus.errors import BusError, SecurityError
    from swarmctl.bus.policy import GCS, OPERATOR
    from swarmctl.bus.security import SessionSecurity, refusal
    from swarmctl.gcs_client import GcsClient

    target = resolve_target(args)
    security = commander = None
    if target.operator is not None:
        security = SessionSecurity.load(OPERATOR, target.operator)
    if target.gcs is not None:
        try:  # only the run's owner can read it (0600): anyone else asks the GCS
            commander = SessionSecurity.load(GCS, target.gcs)
        except SecurityError:
            commander = None
    try:
        return GcsClient.open(target.swarm, target.connect, timeout=args.timeout,
                              security=security, commander=commander)
    except SecurityError:
        raise
    except BusError as exc:
        if security is not None:
            raise
        raise refusal(None, target.connect, exc,
                      "--credentials FILE: the operator's, <run>/security/zenoh/operator.json "
                      "of that run") from None
