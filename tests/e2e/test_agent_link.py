"""The link against the real emulator (`python -m sim`): real MAVLink 2 bytes over UDP."""

from __future__ import annotations

import csv
import math
import time

import pytest

from swarmctl.link.config import VehicleConfig
from swarmctl.link.vehicle import VELOCITY_ONLY, Origin, Vehicle
from tests.e2e.test_agent_support import start_emulator

pytestmark = pytest.mark.e2e


def _connect(ready: dict, sysid: int, flavour: str) -> Vehicle:
    veh = ready["vehicles"][sysid - 1]
    o = ready["origin"]
    cfg = VehicleConfig(url=veh["url"], flavour=flavour, sysid=sysid, heartbeat_timeout=10.0)
    v = Vehicle(cfg, Origin(o["lat"], o["lon"], o["alt"]))
    v.wait_heartbeat()
    v.request_telemetry(50.0)
    v.wait_until(lambda: v.position is not None, 5, "a first position")
    return v


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_takeoff_fly_a_velocity_and_land_on_the_emulator(processes, tmp_path, flavour) -> None:
    homes = [(0.0, 0.0), (7.0, -3.0)]
    emulator, ready = start_emulator(processes, tmp_path, homes, flavour=flavour)
    v = _connect(ready, 2, flavour)
    try:
        assert v.position == pytest.approx((7.0, -3.0, 0.0), abs=0.05)  # home, swarm frame
        zero = lambda: v.send_velocity(0.0, 0.0, 0.0)
        if flavour == "px4":
            for _ in range(10):
                zero()
                time.sleep(0.02)
        v.set_offboard(during=zero if flavour == "px4" else None)
        v.arm(during=zero if flavour == "px4" else None)
        if flavour == "px4":
            climb = lambda: v.send_velocity(0.0, 0.0, 1.5)
            v.wait_until(lambda: v.position[2] > 1.5, 20, "the climb", during=climb)
        else:
            v.takeoff(2.0)  # low: landing at the emulator's land speed takes a while
            v.wait_until(lambda: v.position[2] > 1.8, 20, "the take-off")
        # fly 1 m/s north-east-ish (ENU) for ~2 s at 20 Hz: the vehicle moves that way
        start = v.position
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            v.send_velocity(0.6, 0.8, 0.0)
            v.poll()
            time.sleep(0.05)
        moved = [b - a for a, b in zip(start, v.position, strict=True)]
        assert moved[0] > 0.4 and moved[1] > 0.6 and abs(moved[2]) < 1.0, moved  # climb lag
        assert math.atan2(moved[1], moved[0]) == pytest.approx(math.atan2(0.8, 0.6), abs=0.25)
        assert v.velocity[1] == pytest.approx(0.8, abs=0.2)
        if flavour == "ardupilot":  # the same NAV_LAND for both: land once (it takes seconds)
            v.land()
            v.wait_until(v.on_ground, 30, "touch-down")
    finally:
        v.close()
    # every setpoint the emulator received from us was velocity-only, LOCAL_NED, addressed to 2
    emulator.terminate()  # SIGTERM: the emulator flushes its records and exits
    emulator.wait(timeout=10)
    with (tmp_path / "sim" / "setpoints.csv").open() as f:
        rows = [r for r in csv.DictReader(f)]
    ours = [r for r in rows if r.get("sysid") == "2"]
    assert ours, rows[:3]
    assert all(int(r["type_mask"]) == VELOCITY_ONLY for r in ours)
    assert all(int(r["frame"]) == 1 for r in ours)
