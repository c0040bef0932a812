"""One real agent + the real emulator; the test plays its three neighbours and the GCS on Zenoh.

The agent joins late: it gets the current mode (a translation) from the mode queryable at start,
takes off, and flies with the moving neighbours at the mode's velocity; a neighbour that goes
silent puts it in hold within stale_after and back in flight when it returns; SIGTERM stops it
cleanly (exit 0, session closed, logs flushed).
"""

from __future__ import annotations

import re
import signal
import threading
import time

import numpy as np
import pytest

from swarmctl.bus.codec import AgentState, Command, ModeCommand, decode_state, decode_status, encode
from swarmctl.bus.keys import SwarmKeys
from swarmctl.threads import realtime_refusal
from tests.e2e.test_agent_support import (
    SQUARE,
    SQUARE_EDGES,
    SQUARE_W,
    Hub,
    design_rows,
    read_csv,
    settings_for,
    start_agent,
    start_emulator,
    wait_for,
)

pytestmark = pytest.mark.e2e
SCALE = 4.0
SPEED = 1.0  # m/s east: t1 = SPEED / SCALE on the reference (Lemma 1: velocity = A t)


class FakeNeighbours:
    """Agents 2, 3, 4 at SCALE * p*, moving east at SPEED, publishing at 20 Hz."""

    def __init__(self, hub: Hub, keys: SwarmKeys) -> None:
        self.hub, self.keys = hub, keys
        self.bus = hub.bus  # the tokens go when the hub closes
        for j in (2, 3, 4):
            self.bus.token(keys.alive_agent(j))
        self.silent: set[int] = set()
        self.t0 = time.time()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def position(self, j: int, t: float) -> tuple[float, float, float]:
        p = SCALE * SQUARE[j - 1]
        return (float(p[0] + SPEED * (t - self.t0)), float(p[1]), 2.0)

    def _run(self) -> None:
        seq = 0
        while not self.stop.wait(0.05):
            seq += 1
            now = time.time()
            for j in (2, 3, 4):
                if j not in self.silent:
                    state = AgentState(j, seq, now, self.position(j, now), (SPEED, 0.0, 0.0), 1)
                    self.bus.put(self.keys.state(j), encode(state))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)


def test_late_joiner_follows_the_current_mode_holds_on_silence_and_stops_on_sigterm(
        processes, tmp_path) -> None:
    row = design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)[0]
    _, ready = start_emulator(processes, tmp_path, [(-6.0, -2.0)])
    hub = Hub()
    keys = SwarmKeys("e2e")
    translate = ModeCommand(7, time.time() - 5, time.time() - 5, "translate", Command.FLY,
                            ((0.0, 0.0), (0.0, 0.0)), (SPEED / SCALE, 0.0))
    queried = threading.Event()

    def on_query(_payload) -> bytes:  # the GCS's answer to late joiners: the current mode
        queried.set()
        return encode(translate)

    hub.bus.queryable(keys.mode, on_query)
    states: list[AgentState] = []
    statuses: list = []
    hub.bus.subscribe(keys.state(1), lambda _k, p: states.append(decode_state(p)))
    hub.bus.subscribe(keys.status(1), lambda _k, p: statuses.append(decode_status(p)))
    fakes = FakeNeighbours(hub, keys)
    try:
        # standalone, the agent asks for real-time scheduling itself (the launcher does it for
        # a swarm once all are airborne), where the host allows it
        rt = 1 if realtime_refusal() is None else 0
        settings = settings_for(row, ready["vehicles"][0]["url"], hub, tmp_path, altitude=2.0,
                                stale_after=0.4, realtime=rt)
        agent = start_agent(processes, settings, tmp_path)
        assert queried.wait(20), "the agent never asked for the current mode"
        wait_for(lambda: statuses and statuses[-1].mode_seq == 7, 20, "mode seq 7 active")

        def tracking() -> bool:
            if len(states) < 40:
                return False
            s = states[-1]
            target = fakes.position(2, s.t)  # agent 1 sits at SCALE*p1* = SCALE*p2* - (2S, 0)
            return (abs(s.position[0] - (target[0] - 2 * SCALE)) < 0.3
                    and abs(s.position[1] - target[1]) < 0.3)

        wait_for(tracking, 30, "agent 1 to take its place in the moving square")
        time.sleep(2.5)
        recent = [s for s in states if s.t > time.time() - 2.0 and s.flags & 1]
        a, b = recent[0], recent[-1]  # mean velocity over ~2 s, from the displacement
        vel = (np.array(b.position[:2]) - np.array(a.position[:2])) / (b.t - a.t)
        assert vel[0] == pytest.approx(SPEED, rel=0.1) and abs(vel[1]) < 0.1, vel

        # neighbour 3 goes silent: hold within stale_after, then flight again when it is back
        silent_at = time.time()
        fakes.silent.add(3)
        wait_for(lambda: statuses[-1].stale == (3,), 5, "neighbour 3 reported stale")
        time.sleep(0.5)
        fakes.silent.clear()
        wait_for(lambda: statuses[-1].stale == (), 5, "neighbour 3 fresh again")
        time.sleep(0.5)
        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=15) == 0, agent.stdout.read()
        rows = read_csv(tmp_path / "agent-1.csv")
        hold_ts = [float(r["t"]) for r in rows if r["hold"] == "1" and float(r["t"]) > silent_at]
        assert hold_ts and hold_ts[0] - silent_at <= 0.4 + 0.2, hold_ts[:1]
        assert rows[-1]["hold"] == "0"  # recovered
        log = (tmp_path / "agent-1.log").read_text()
        assert "current mode from the GCS: 'translate' seq 7" in log
        # asked to stop, it lands its vehicle first (a stopped agent leaves nothing flying)
        assert "stop requested (signal): landing before exit" in log
        assert "exit: phase LANDED" in log
        if rt:
            assert re.search(r"scheduling: SCHED_RR priority 1 \(\d+ thread\(s\)\)", log), log

        # restarted, it takes off again and appends to its records
        statuses.clear()
        agent = start_agent(processes, settings, tmp_path)
        wait_for(lambda: statuses and statuses[-1].ticks > 10, 30, "the restarted agent flying")
        assert "restart: this agent ran here before" in (tmp_path / "agent-1.log").read_text()
        assert len(read_csv(tmp_path / "agent-1.csv")) > len(rows)  # the earlier rows kept
        # killed outright mid-flight and restarted over its flying vehicle: it takes over
        agent.kill()
        agent.wait(timeout=10)
        statuses.clear()
        agent = start_agent(processes, settings, tmp_path)
        wait_for(lambda: statuses and statuses[-1].ticks > 10, 20, "the restarted agent flying")
        assert "taking over in flight" in (tmp_path / "agent-1.log").read_text()
        # a LAND mode (the GCS's `swarmctl land`): it lands on the activation tick and exits 0
        land = ModeCommand(8, time.time(), time.time() + 0.3, "land", Command.LAND,
                           ((0.0, 0.0), (0.0, 0.0)), (0.0, 0.0))
        hub.bus.put(keys.mode, encode(land))
        assert agent.wait(timeout=30) == 0
        log = (tmp_path / "agent-1.log").read_text()
        assert "switched to mode 'land' seq 8" in log and "landed" in log
    finally:
        fakes.close()
        hub.close()
