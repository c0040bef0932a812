"""The agent's tick step and control loop, driven by a fake clock, fake neighbours and a fake
vehicle: no sockets, no threads, no real time."""

from __future__ import annotations

import math

import pytest

from swarmctl.agent.loop import ControlLoop
from swarmctl.agent.records import CSV_FIXED, TickLog
from swarmctl.agent.scheduling import RealtimeLevels
from swarmctl.agent.tick import HOLD, OVERLOADED, SPEED_CLIPPED, STALE, Controller, TickInput
from swarmctl.bus.codec import AgentCommand, AgentState, Command, ModeCommand
from swarmctl.control import AgentRow, Limits

P = 0.05  # control period
ZERO2 = ((0.0, 0.0), (0.0, 0.0))


class FakeClock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def time(self) -> float:
        return self.t

    perf = time

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)


class FakeVehicle:
    """Moves with the commanded velocity; its telemetry stops when `link_lost`."""

    def __init__(self, clock: FakeClock, position=(0.0, 0.0, 5.0)) -> None:
        self.clock = clock
        self.position = position
        self.position_time = clock.t
        self.velocity = (0.0, 0.0, 0.0)
        self.sent: list[tuple[float, float, float]] = []
        self.link_lost = False

    def poll(self) -> int:
        if self.link_lost:
            return 0
        self.position_time = self.clock.t
        return 1

    def send_velocity(self, vx: float, vy: float, vz: float) -> bool:
        self.sent.append((vx, vy, vz))
        x, y, z = self.position
        self.position = (x + vx * P, y + vy * P, z + vz * P)
        return True


class FakeNeighbours:
    """Neighbours at fixed positions whose states for tick t arrive `delay` s after t."""

    def __init__(self, clock: FakeClock, positions: dict[int, tuple], delay: float = 0.002):
        self.clock, self.positions, self.delay = clock, positions, delay
        self.ids = tuple(positions)
        self.slots: list = [None] * len(self.ids)
        self.silent: set[int] = set()
        self.flags: dict[int, int] = {}

    def wait_fresh(self, t_min, timeout, give_up_before=float("-inf")) -> bool:
        self.clock.sleep(min(self.delay, max(0.0, timeout)))
        t_tick = t_min + P / 2
        for j, nid in enumerate(self.ids):
            if nid not in self.silent:
                st = AgentState(nid, 1, t_tick, self.positions[nid], (0.0, 0.0, 0.0),
                                self.flags.get(nid, 0))
                self.slots[j] = (st, self.clock.t, self.clock.t)
        return not self.silent


def square_controller(**kw) -> Controller:
    row = AgentRow(1, 1.0, (2, 3), (1.0, 1.0),
                   tuple((0.0, 0.0) for _ in range(6)))  # 2D: t1 t2 E11 E12 E21 E22
    return Controller(row, kw.pop("h", 1.0), 2, P, kw.pop("stale_after", 0.2),
                      kw.pop("limits", Limits(max_speed=3.0, altitude=5.0)), **kw)


def make_loop(tmp_path, ctl: Controller | None = None, stop_after: int = 40,
              neighbours: dict | None = None, realtime: RealtimeLevels | None = None):
    clock = FakeClock()
    vehicle = FakeVehicle(clock)
    ns = FakeNeighbours(clock, neighbours or {2: (1.0, 0.0, 5.0), 3: (0.0, 1.0, 5.0)})
    ctl = ctl or square_controller()
    logged: list[str] = []
    records = TickLog(tmp_path / "agent-1.csv", ns.ids)
    published: list[tuple[float, bool]] = []
    inbox: list = []

    def drain() -> None:
        while inbox:
            msg = inbox.pop(0)
            said = (ctl.offer_mode(msg, clock.t) if isinstance(msg, ModeCommand)
                    else ctl.offer_command(msg))
            if said:
                logged.append(said)

    loop = ControlLoop(
        controller=ctl, clock=clock, vehicle=vehicle, neighbours=ns,
        publish=lambda t, pose: published.append((t, pose)), drain=drain,
        status=lambda: False, stopped=lambda: len(vehicle.sent) >= stop_after,
        log=logged.append, records=records,
        realtime=realtime or RealtimeLevels(round(1 / P), logged.append))
    return loop, clock, vehicle, ns, inbox, logged, records


def rows(records: TickLog, tmp_path) -> list[dict[str, str]]:
    records.close()
    lines = (tmp_path / "agent-1.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert head[:len(CSV_FIXED)] == list(CSV_FIXED)
    return [dict(zip(head, line.split(","), strict=True)) for line in lines[1:]]


# ------------------------------------------------------------------------ the step function
def test_step_holds_on_a_stale_neighbour_and_on_stale_own_telemetry() -> None:
    ctl = square_controller()
    fresh = lambda t: (AgentState(2, 1, t, (1.0, 0.0, 5.0), (0, 0, 0)), t, t)
    inp = TickInput(10.0, 200, 10.001, (0.0, 0.0, 5.0), 10.0, [fresh(10.0), fresh(10.0)])
    d = ctl.step(inp)
    assert not d.hold and d.v[0] > 0 and not d.flags & HOLD  # pulled towards neighbour 2
    old = fresh(9.5)  # older than stale_after = 0.2 s
    d = ctl.step(inp._replace(neighbours=[fresh(10.0), old]))
    assert d.hold and d.stale == (3,) and d.flags & HOLD and d.flags & STALE
    assert d.v[:2] == (0.0, 0.0) and any("stale neighbours [3]" in e for e in d.events)
    d = ctl.step(inp._replace(neighbours=[fresh(10.0), None]))  # never heard: stale too
    assert d.hold and d.stale == (3,)
    d = ctl.step(inp._replace(own_time=9.7))  # own position 0.3 s old
    assert d.hold and d.stale == () and any("own telemetry older" in e for e in d.events)
    assert ctl.stale_ticks == 2 and ctl.ticks == 4


def test_step_counts_speed_clips_and_flags_them() -> None:
    ctl = square_controller(h=100.0, limits=Limits(max_speed=0.5, altitude=5.0))
    st = lambda nid, p: (AgentState(nid, 1, 10.0, p, (0, 0, 0)), 10.0, 10.0)
    d = ctl.step(TickInput(10.0, 200, 10.0, (0.0, 0.0, 5.0), 10.0,
                           [st(2, (10.0, 0.0, 5.0)), st(3, (0.0, 10.0, 5.0))]))
    assert d.speed_clipped and d.flags & SPEED_CLIPPED
    assert math.hypot(d.v[0], d.v[1]) == pytest.approx(0.5)
    assert ctl.speed_clips == 1


def test_mode_of_another_dimension_is_counted_and_ignored() -> None:
    ctl = square_controller()
    mode3 = ModeCommand(1, 0.0, 0.0, "m", Command.FLY, ((0.0,) * 3,) * 3, (0.0,) * 3)
    assert "it is 3D" in ctl.offer_mode(mode3, 0.0) and ctl.foreign_modes == 1
    assert ctl.schedule.active.seq == 0


# ------------------------------------------------------------------------ the loop
def test_loop_flies_towards_the_neighbours_and_records_every_tick(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    assert loop.run() == "stop"
    assert len(vehicle.sent) == 40 and vehicle.position[0] > 0.0
    table = rows(records, tmp_path)
    assert len(table) == 40 and all(r["hold"] == "0" for r in table)
    ticks = [int(r["tick"]) for r in table]
    assert ticks == list(range(ticks[0], ticks[0] + 40))  # one row per tick, aligned
    assert all(float(r["t"]) == pytest.approx(int(r["tick"]) * P, abs=1e-3) for r in table)
    assert loop.stats.overruns == 0 and len(loop.stats.latencies) == 40


def test_loop_switches_mode_on_the_activation_tick(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    k0 = math.floor(clock.t / P) + 1
    at = (k0 + 10) * P - 1e-3 * P  # what the GCS sends: a hair before tick k0 + 10
    inbox.append(ModeCommand(1, clock.t, at, "east", Command.FLY, ZERO2, (0.5, 0.0)))
    loop.run()
    switched = [e for e in logged if "switched to mode 'east'" in e]
    assert switched == [f"tick {k0 + 10}: switched to mode 'east' seq 1 (FLY) "
                        f"activate_at={at:.3f}"]
    table = rows(records, tmp_path)
    seqs = {int(r["tick"]): int(r["mode_seq"]) for r in table}
    assert seqs[k0 + 9] == 0 and seqs[k0 + 10] == 1


def test_loop_holds_while_a_neighbour_is_silent_and_recovers(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path, stop_after=60)
    original = vehicle.send_velocity

    def send(vx, vy, vz):  # neighbour 3 silent from the 10th to the 30th setpoint
        if len(vehicle.sent) == 10:
            ns.silent.add(3)
        if len(vehicle.sent) == 30:
            ns.silent.clear()
        return original(vx, vy, vz)

    vehicle.send_velocity = send
    loop.run()
    holds = [r["hold"] for r in rows(records, tmp_path)]
    first = holds.index("1")
    # held within stale_after (0.2 s = 4 ticks) of the silence; flying again on the first tick
    # with its state back (the 31st: the 30th decided before the silence ended)
    assert 10 < first <= 10 + 5
    assert holds[first:31] == ["1"] * (31 - first) and holds[31:] == ["0"] * 29
    assert any("stale neighbours [3]" in e for e in logged)
    assert any("all neighbours fresh again" in e for e in logged)


def test_loop_holds_when_the_vehicle_link_is_lost(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    original = vehicle.send_velocity

    def send(vx, vy, vz):
        vehicle.link_lost = len(vehicle.sent) >= 10
        return original(vx, vy, vz)

    vehicle.send_velocity = send
    loop.run()
    holds = [r["hold"] for r in rows(records, tmp_path)]
    assert holds[:10] == ["0"] * 10 and holds[-1] == "1" and "1" in holds[11:16]
    assert any("own telemetry older" in e for e in logged)


def test_land_command_and_land_mode_end_the_loop(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    inbox.append(AgentCommand(3, clock.t, Command.LAND, 0))
    assert loop.run() == "land" and vehicle.sent == [] and "command LAND seq 3" in logged
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    inbox.append(AgentCommand(3, clock.t, Command.LAND, 7))  # for another agent: ignored
    inbox.append(ModeCommand(2, clock.t, clock.t + 5 * P, "land", Command.LAND, ZERO2,
                             (0.0, 0.0)))
    assert loop.run() == "land" and 3 <= len(vehicle.sent) <= 6
    assert loop.controller.land_requested


def test_hold_and_fly_commands_toggle_the_hold(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    inbox.append(AgentCommand(1, clock.t, Command.HOLD, 1))
    loop.run()
    assert all(r["hold"] == "1" for r in rows(records, tmp_path))


def test_a_late_start_skips_the_missed_ticks_and_counts_an_overrun(tmp_path) -> None:
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path)
    original = vehicle.send_velocity

    def send(vx, vy, vz):
        if len(vehicle.sent) == 10:
            clock.t += 3.3 * P  # the host stalls for 3.3 periods after this tick's setpoint
        return original(vx, vy, vz)

    vehicle.send_velocity = send
    loop.run()
    ticks = [int(r["tick"]) for r in rows(records, tmp_path)]
    gaps = [b - a for a, b in zip(ticks, ticks[1:], strict=False)]
    assert loop.stats.overruns == 1
    assert sorted(set(gaps)) == [1, 4] and gaps.count(4) == 1  # 3 ticks skipped, none run late


def test_an_overloaded_neighbour_takes_the_agent_out_of_real_time(tmp_path) -> None:
    levels = RealtimeLevels(round(1 / P), lambda _text: None)
    levels.engage(publish_first=False)
    loop, clock, vehicle, ns, inbox, logged, records = make_loop(tmp_path, realtime=levels)
    original = vehicle.send_velocity

    def send(vx, vy, vz):
        if len(vehicle.sent) == 5:
            ns.flags[3] = OVERLOADED
        return original(vx, vy, vz)

    vehicle.send_velocity = send
    loop.run()
    assert not levels.on and levels.overload_flag == OVERLOADED
    assert loop.controller.flags & OVERLOADED  # spread on: its own states carry the flag
