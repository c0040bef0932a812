"""The agent's vehicle procedures: connect, take off (or take over in flight), land and disarm.

Each is a bounded sequence of link commands and telemetry waits; ``during`` is called while
waiting (the runtime keeps publishing, reading the GCS's messages and reporting meanwhile), and
may raise to abort the wait (a stop request).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

from swarmctl.agent.settings import AgentSettings
from swarmctl.link.errors import LinkError
from swarmctl.link.vehicle import Vehicle

During = Callable[[], None]
DISARM_WAIT = 5.0  # s after touch-down for the autopilot's own disarm


def fmt(p) -> str:
    return "none" if p is None else "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def connect(s: AgentSettings, log: Callable[[str], None]) -> Vehicle:
    """Open the link and wait for the vehicle's heartbeat, first position and landed state."""
    v = Vehicle(s.vehicle, s.origin, s.shared_origin)
    try:
        v.wait_heartbeat()
        rates = v.request_telemetry(1.0 / s.control_period)
        v.wait_until(lambda: v.position is not None, s.vehicle.heartbeat_timeout,
                     "a first position")
        try:  # landed state tells a fresh start from a take-over in flight (agent restarted)
            v.wait_until(lambda: v.landed_state is not None, 1.5, "EXTENDED_SYS_STATE")
        except LinkError:
            log("no EXTENDED_SYS_STATE from the vehicle: assuming it is on the ground")
    except BaseException:
        v.close()
        raise
    log(f"vehicle {s.vehicle.url} ({s.vehicle.flavour}) up, home {fmt(v.home)}, telemetry "
        f"rate requests {rates}")
    return v


def take_off(v: Vehicle, s: AgentSettings, during: During, log: Callable[[str], None]) -> None:
    """Climb to the settings' altitude: ArduPilot through NAV_TAKEOFF, PX4 in offboard; over a
    vehicle already flying (a restarted agent) take over and climb without taking off."""
    target = s.altitude
    home_z = v.home[2] if v.home else 0.0
    stream = lambda: (v.send_velocity(0.0, 0.0, 0.0), during())

    def climb() -> None:
        vz = max(-1.0, min(s.max_speed, 1.5 * (target - v.position[2])))
        v.send_velocity(0.0, 0.0, vz)
        during()

    climbed = lambda: v.position[2] >= target - 0.5
    if v.armed and not v.on_ground() and v.landed_state is not None:
        log(f"vehicle already airborne at {fmt(v.position)}: taking over in flight")
        v.set_offboard(during=stream)
        v.wait_until(climbed, s.takeoff_timeout, f"the climb to {target:g} m", during=climb,
                     step=0.05)
    elif s.vehicle.flavour == "px4":
        for _ in range(10):  # PX4 accepts OFFBOARD only while setpoints stream
            v.send_velocity(0.0, 0.0, 0.0)
            time.sleep(0.02)
        v.set_offboard(during=stream)
        v.arm(during=stream)
        v.wait_until(climbed, s.takeoff_timeout, f"the climb to {target:g} m", during=climb,
                     step=0.05)
    else:
        v.set_offboard(during=during)
        v.arm(during=during)
        v.takeoff(target - home_z, during=during)
        v.wait_until(climbed, s.takeoff_timeout, f"the take-off to {target:g} m", during=during)
    v.landed_state_stream(False)  # not read in flight; land() asks for it again
    log(f"airborne at {fmt(v.position)}")


def land(v: Vehicle, s: AgentSettings, during: During, log: Callable[[str], None]) -> None:
    """NAV_LAND, wait for the touch-down (land_timeout), then for the disarm: autopilots disarm
    a second or so after touch-down, and landed means disarmed too."""
    log(f"landing at {fmt(v.position)}")
    v.landed_state_stream(True)
    v.land(during=during)
    v.wait_until(v.on_ground, s.land_timeout, "touch-down", during=during)
    try:
        v.wait_until(lambda: not v.armed, DISARM_WAIT, "the disarm after touch-down",
                     during=during)
    except LinkError:
        log(f"still armed {DISARM_WAIT:g} s after touch-down: disarming")
        with contextlib.suppress(LinkError):
            v.disarm(during=during)
    log("landed")
