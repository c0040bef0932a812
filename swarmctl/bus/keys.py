"""Key expressions of one swarm, declared once: every key lives under ``swarm/<name>/``.

    swarm/<name>/agent/<id>/state     AgentState, published by agent <id> every control tick
    swarm/<name>/agent/<id>/status    AgentStatus, published by agent <id> at ~2 Hz
    swarm/<name>/near/<cx>/<cy>/<id>  AgentState of agent <id> in the horizontal spatial cell
                                      (cx, cy): the proximity subscription of collision
                                      avoidance (swarmctl/bus/proximity.py)
    swarm/<name>/agent/<id>/cmd       AgentCommand addressed to agent <id> (land, exit)
    swarm/<name>/cmd                  AgentCommand addressed to every agent
    swarm/<name>/mode                 ModeCommand published by the GCS; also a queryable of the GCS
                                      that answers the current ModeCommand (late joiners)
    swarm/<name>/gcs/request          queryable of the GCS: Request in, Reply out
    swarm/<name>/alive/agent/<id>     liveliness token of agent <id>
    swarm/<name>/alive/gcs            liveliness token of the ground station
    swarm/<name>/alive/router         liveliness token of the swarm's router (swarmctl router)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from swarmctl.bus.errors import BusError

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_MAX_ID = 65535


def check_swarm_name(name: str) -> str:
    """A swarm name is one key chunk: letters, digits, '_' or '-' (no '/', '*', '$', '?', '#')."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise BusError(
            f"swarm name {name!r} is not a valid key chunk; use 1-64 letters, digits, '_' or '-'"
        )
    return name


def _check_id(agent_id: int) -> int:
    if not isinstance(agent_id, int) or isinstance(agent_id, bool) or not 1 <= agent_id <= _MAX_ID:
        raise BusError(
            f"agent id {agent_id!r} must be an integer in 1..{_MAX_ID} (the MAVLink sysid)"
        )
    return agent_id


@dataclass(frozen=True)
class SwarmKeys:
    """The key expressions of the swarm called ``name``."""

    name: str

    def __post_init__(self) -> None:
        check_swarm_name(self.name)

    @property
    def root(self) -> str:
        return f"swarm/{self.name}"

    def state(self, agent_id: int) -> str:
        return f"{self.root}/agent/{_check_id(agent_id)}/state"

    def pose(self, agent_id: int) -> str:
        """The agent's state again, a few times a second (the GCS's view; see docs/bus.md)."""
        return f"{self.root}/agent/{_check_id(agent_id)}/pose"

    def status(self, agent_id: int) -> str:
        return f"{self.root}/agent/{_check_id(agent_id)}/status"

    def near(self, cell: tuple[int, int], agent_id: int) -> str:
        """Agent <id>'s state on the proximity key of the cell it is in."""
        return f"{self.root}/near/{int(cell[0])}/{int(cell[1])}/{_check_id(agent_id)}"

    def near_cell(self, cell: tuple[int, int]) -> str:
        """Every agent's state in one cell (what a nearby agent subscribes to)."""
        return f"{self.root}/near/{int(cell[0])}/{int(cell[1])}/*"

    @property
    def all_near(self) -> str:
        return f"{self.root}/near/**"

    def near_of(self, key: str) -> tuple[tuple[int, int], int] | None:
        """(cell, agent id) of a proximity key of this swarm, else None."""
        parts = str(key).split("/")
        if (len(parts) != 6 or parts[0] != "swarm" or parts[1] != self.name
                or parts[2] != "near"):
            return None
        try:
            cx, cy, aid = int(parts[3]), int(parts[4]), int(parts[5])
        except ValueError:
            return None
        return ((cx, cy), aid) if 1 <= aid <= _MAX_ID else None

    def agent_cmd(self, agent_id: int) -> str:
        return f"{self.root}/agent/{_check_id(agent_id)}/cmd"

    @property
    def cmd_all(self) -> str:
        return f"{self.root}/cmd"

    @property
    def all_states(self) -> str:
        """Every agent's state (the GCS and recorders; agents subscribe to neighbours only)."""
        return f"{self.root}/agent/*/state"

    @property
    def all_poses(self) -> str:
        """Every agent's low-rate pose: what the GCS needs for shape error and records."""
        return f"{self.root}/agent/*/pose"

    @property
    def all_status(self) -> str:
        return f"{self.root}/agent/*/status"

    @property
    def mode(self) -> str:
        return f"{self.root}/mode"

    @property
    def gcs_request(self) -> str:
        return f"{self.root}/gcs/request"

    def alive_agent(self, agent_id: int) -> str:
        return f"{self.root}/alive/agent/{_check_id(agent_id)}"

    @property
    def alive_agents(self) -> str:
        return f"{self.root}/alive/agent/*"

    @property
    def alive_gcs(self) -> str:
        return f"{self.root}/alive/gcs"

    @property
    def alive_router(self) -> str:
        return f"{self.root}/alive/router"

    @property
    def everything(self) -> str:
        """All traffic of this swarm (the GCS recorder)."""
        return f"{self.root}/**"

    def agent_of(self, key: str) -> int | None:
        """The agent id in an ``.../agent/<id>/...`` or ``.../alive/agent/<id>`` key, else None."""
        parts = str(key).split("/")
        if len(parts) < 4 or parts[0] != "swarm" or parts[1] != self.name:
            return None
        for i, part in enumerate(parts[2:-1], start=2):
            if part == "agent":
                tail = parts[i + 1]
                return int(tail) if tail.isdigit() and 1 <= int(tail) <= _MAX_ID else None
        return None
