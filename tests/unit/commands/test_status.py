"""`swarmctl status`'s table from what the GCS and the agents said (no bus): rows and notes."""

from __future__ import annotations

import time

from swarmctl.avoidance import HELD_NOTE
from swarmctl.bus.codec import AgentState, AgentStatus, Phase
from swarmctl.commands.status import table


def _status(i: int, note: str = "", link_drops=(0, 0, 0, 0, 0)) -> AgentStatus:
    return AgentStatus(i, 1, time.time(), Phase.FLYING, 0, 10, 0, 0, 0, 0, 0, 0.001, 0.002,
                       (), note, 40, 1.02, link_drops=link_drops)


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


def test_the_vehicles_links_refusals_are_shown_per_agent_with_their_kinds() -> None:
    text = table(None, {}, {1: _status(1), 2: _status(2, link_drops=(3, 40, 5, 0, 0))}, 100.0)
    header, row1, row2 = text.splitlines()[1:4]
    assert "link" in header.split()
    col = header.split().index("link")
    assert row1.split()[col] == "0" and row2.split()[col] == "48"
    assert "note: agent 2's vehicle link refused 3 spoofed, 40 unsigned, 5 badsig" in text
    assert "agent 1's" not in text
