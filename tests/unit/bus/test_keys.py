"""Key builders: the documented scheme, agent ids and swarm names validated."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys


def test_documented_scheme() -> None:
    k = SwarmKeys("paper8")
    assert k.state(3) == "swarm/paper8/agent/3/state"
    assert k.status(3) == "swarm/paper8/agent/3/status"
    assert k.agent_cmd(3) == "swarm/paper8/agent/3/cmd"
    assert k.cmd_all == "swarm/paper8/cmd"
    assert k.mode == "swarm/paper8/mode"
    assert k.gcs_request == "swarm/paper8/gcs/request"
    assert k.alive_agent(3) == "swarm/paper8/alive/agent/3"
    assert k.alive_agents == "swarm/paper8/alive/agent/*"
    assert k.alive_gcs == "swarm/paper8/alive/gcs"
    assert k.all_states == "swarm/paper8/agent/*/state"
    assert k.pose(3) == "swarm/paper8/agent/3/pose"
    assert k.all_poses == "swarm/paper8/agent/*/pose"
    assert k.agent_of(k.pose(3)) == 3
    assert k.everything == "swarm/paper8/**"


@given(st.integers(1, 65535))
def test_agent_of_inverts_the_builders(i: int) -> None:
    k = SwarmKeys("s-1")
    for key in (k.state(i), k.status(i), k.agent_cmd(i), k.alive_agent(i)):
        assert k.agent_of(key) == i
    assert SwarmKeys("other").agent_of(k.state(i)) is None
    assert k.agent_of(k.mode) is None


@pytest.mark.parametrize("name", ["", "a/b", "a*", "$x", "a b", "x" * 65, "é"])
def test_bad_swarm_names(name: str) -> None:
    with pytest.raises(BusError, match="key chunk"):
        SwarmKeys(name)


@pytest.mark.parametrize("agent", [0, -1, 65536, True, 1.5])
def test_bad_agent_ids(agent) -> None:
    with pytest.raises(BusError, match="agent id"):
        SwarmKeys("s").state(agent)
