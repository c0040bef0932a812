"""`swarmctl status`'s table from what the GCS and the agents said (no bus)."""

from __future__ import annotations

import time

from swarmctl.avoidance import HELD_NOTE
from swarmctl.bus.codec import AgentState, AgentStatus, Phase
from swarmctl.commands.status import table


def _status(i: int, note: str = "") -> AgentStatus:
    return AgentStatus(i, 1, time.time(), Phase.FLYING, 0, 10, 0, 0, 0, 0, 0, 0.001, 0.002,
                       (), note, 40, 1.02)


def test_agents_held_still_by_collision_avoidance_get_a_note() -> None:
    now = time.time()
    states = {i: AgentState(i, 1, now, (float(i), 0.0, 3.0), (0.0, 0.0, 0.0), 1)
              for i in (1, 2, 3)}
    status = {1: _status(1, f"{HELD_NOTE} for 4 s (the formation wants it closer than d_safe)"),
              2: _status(2, "collision avoidance changed the command"),
              3: _status(3, f"x; {HELD_NOTE} for 9 s")}
    text = table(None, states, status, now)
    assert "note: collision avoidance holds agent(s) [1, 3] still" in text
    assert "holds agent" not in table(None, states, {2: status[2]}, now)
