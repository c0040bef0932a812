"""`swarmctl status`'s table: each agent's row and its notes."""

from __future__ import annotations

from swarmctl.bus.codec import AgentStatus, Phase
from swarmctl.commands.status import table


def _status(i: int, link_drops=(0, 0, 0, 0, 0)) -> AgentStatus:
    return AgentStatus(i, 1, 100.0, Phase.FLYING, 0, 10, 0, 0, 0, 0, 0, 0.001, 0.002,
                       link_drops=link_drops)


def test_the_vehicle_links_refusals_are_shown_per_agent_with_their_kinds() -> None:
    text = table(None, {}, {1: _status(1), 2: _status(2, (3, 40, 5, 0, 0))}, 100.0)
    header, row1, row2 = text.splitlines()[1:4]
    assert "link" in header.split()
    col = header.split().index("link")
    assert row1.split()[col] == "0" and row2.split()[col] == "48"
    assert "note: agent 2's vehicle link refused 3 spoofed, 40 unsigned, 5 badsig" in text
    assert "agent 1's" not in text
