"""Four real agent processes + the real emulator + real Zenoh on 127.0.0.1 (the square design).

One flight covers: take-off from scattered homes, convergence to an affine image of p*, a mode
switch on the same tick for every agent, a malformed payload on a neighbour key (counted, ignored),
killing a neighbour (the others hold within stale_after), and landing on command (exit 0).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from swarmctl.bus.codec import (
    AgentCommand,
    Command,
    ModeCommand,
    Phase,
    decode_state,
    decode_status,
    encode,
)
from swarmctl.bus.keys import SwarmKeys
from tests.e2e.test_agent_support import (
    SQUARE,
    SQUARE_EDGES,
    SQUARE_W,
    Hub,
    design_rows,
    read_csv,
    settings_for,
    shape_error,
    start_agent,
    start_emulator,
    wait_for,
)

pytestmark = pytest.mark.e2e
HOMES = [(-4.0, -3.0), (5.0, -5.0), (3.0, 6.0), (-6.0, 2.0)]


def test_square_swarm_flies_switches_holds_and_lands(processes, tmp_path) -> None:
    rows = design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)
    _, ready = start_emulator(processes, tmp_path, HOMES)
    hub = Hub()
    keys = SwarmKeys("e2e")
    statuses: dict[int, object] = {}

    def on_status(_key, payload) -> None:
        st = decode_status(payload)
        statuses[st.id] = st

    states: dict[int, object] = {}

    def on_state(_key, payload) -> None:
        try:
            st = decode_state(payload)
        except Exception:
            return  # the malformed payload this test publishes itself
        states[st.id] = st

    hub.bus.subscribe(keys.all_status, on_status)
    hub.bus.subscribe(keys.all_states, on_state)
    try:
        agents = {}
        for row, veh in zip(rows, ready["vehicles"], strict=True):
            s = settings_for(row, veh["url"], hub, tmp_path, altitude=1.5 + row["id"] * 0.3)
            agents[row["id"]] = start_agent(processes, s, tmp_path)

        def flying() -> bool:
            return len(statuses) == 4 and all(
                st.phase in (Phase.FLYING, Phase.HOLD) for st in statuses.values())

        wait_for(flying, 60, "all four agents flying")

        def positions() -> np.ndarray:
            return np.array([states[i].position[:2] for i in range(1, 5)])

        wait_for(lambda: shape_error(positions(), SQUARE) < 0.02, 30, "shape error < 2 %")

        # a malformed payload on agent 2's state key: counted by its neighbours, ignored
        for _ in range(3):
            hub.bus.put(keys.state(2), b"not a swarm message")
        # a slow rotation, activated half a second ahead: every agent switches on the same tick
        activate = time.time() + 0.5
        rot = ModeCommand(1, time.time(), activate, "rotate", Command.FLY,
                          ((0.0, -0.2), (0.2, 0.0)), (0.0, 0.0))
        hub.bus.put(keys.mode, encode(rot))
        wait_for(lambda: all(st.mode_seq == 1 for st in statuses.values()), 10, "mode seq 1")
        time.sleep(1.0)
        switch_ticks = set()
        for i in range(1, 5):
            log = (tmp_path / f"agent-{i}.log").read_text()
            line = next(x for x in log.splitlines() if "switched to mode 'rotate'" in x)
            switch_ticks.add(int(line.split("tick ")[1].split(":")[0]))
        assert len(switch_ticks) == 1, f"agents switched on different ticks: {switch_ticks}"
        assert switch_ticks.pop() * 0.05 >= activate - 1e-6
        wait_for(lambda: all(statuses[j].dropped >= 3 for j in (1, 3, 4)), 5,
                 "the malformed payloads to be counted by agent 2's neighbours")
        assert all(not statuses[j].stale for j in (1, 3, 4)), "a bad payload made a link stale"

        # kill agent 4: its neighbours (all the others) hold within stale_after
        killed_at = time.time()
        agents[4].kill()
        agents[4].wait(timeout=10)
        wait_for(lambda: all(4 in statuses[j].stale for j in (1, 2, 3)), 5, "agent 4 seen stale")
        time.sleep(1.0)  # a few status periods: the CSV rows of the hold are flushed
        for j in (1, 2, 3):
            rows_j = read_csv(tmp_path / f"agent-{j}.csv")
            first_hold = next(float(r["t"]) for r in rows_j
                              if float(r["t"]) > killed_at and r["hold"] == "1")
            assert first_hold - killed_at <= 0.5 + 0.25, (j, first_hold - killed_at)
            held = [r for r in rows_j if float(r["t"]) > first_hold]
            assert held and all(r["hold"] == "1" for r in held)
            assert all(abs(float(r["vx_cmd"])) < 1e-9 and abs(float(r["vy_cmd"])) < 1e-9
                       for r in held)

        # land everyone that is left; they exit 0
        hub.bus.put(keys.cmd_all, encode(AgentCommand(1, time.time(), Command.LAND)))
        for j in (1, 2, 3):
            assert agents[j].wait(timeout=40) == 0, agents[j].stdout.read()
        assert all("landed" in (tmp_path / f"agent-{j}.log").read_text() for j in (1, 2, 3))
    finally:
        hub.close()
