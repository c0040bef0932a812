"""Autopilot flavours: what the heartbeat says, how custom_mode encodes a mode, and the timeouts.

ArduPilot Copter custom_mode is the mode number. PX4 packs
  custom_mode = main_mode << 16 | sub_mode << 24.
Every mode maps to one emulator behaviour: hold, guided (offboard setpoints), takeoff, land, rtl,
auto (runs the stored mission, sim/mission.py), manual (no pilot: holds).
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2


@dataclass(frozen=True)
class Mode:
    name: str
    custom_mode: int
    behaviour: str  # hold | guided | takeoff | land | rtl | auto | manual
    armable: bool


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Flavour:
    name: str
    autopilot: int
    modes: tuple[Mode, ...]
    initial_mode: str
    guided_mode: str     # the mode in which offboard setpoints are applied
    hold_mode: str       # what the vehicle switches to when an offboard stream is lost (PX4)
    after_takeoff: str   # mode after a NAV_TAKEOFF completes
    setpoint_timeout: float
    takeoff_needs_guided: bool

    def by_name(self, name: str) -> Mode:
        for mode in self.modes:
            if mode.name == name:
                return mode
        raise KeyError(name)

    def by_custom(self, custom_mode: int) -> Mode | None:
        for mode in self.modes:
            if mode.custom_mode == custom_mode:
                return mode
        return None


ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=(
        Mode("STABILIZE", 0, "manual", True),
        Mode("ALT_HOLD", 2, "manual", True),
        Mode("AUTO", 3, "auto", False),
        Mode("GUIDED", 4, "guided", True),
        Mode("LOITER", 5, "hold", True),
        Mode("RTL", 6, "rtl", False),
        Mode("LAND", 9, "land", False),
        Mode("POSHOLD", 16, "hold", True),
        Mode("BRAKE", 17, "hold", False),
    ),
    initial_mode="STABILIZE",
    guided_mode="GUIDED",
    hold_mode="GUIDED",  # ArduPilot stays in GUIDED and stops after GUID_TIMEOUT
    after_takeoff="GUIDED",
    setpoint_timeout=3.0,
    takeoff_needs_guided=True,
)

PX4 = Flavour(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    modes=(
        Mode("MANUAL", px4_mode(1), "manual", True),
        Mode("ALTCTL", px4_mode(2), "manual", True),
        Mode("POSCTL", px4_mode(3), "hold", True),
        Mode("AUTO.READY", px4_mode(4, 1), "hold", True),
        Mode("AUTO.TAKEOFF", px4_mode(4, 2), "takeoff", True),
        Mode("AUTO.LOITER", px4_mode(4, 3), "hold", True),
        Mode("AUTO.MISSION", px4_mode(4, 4), "auto", True),
        Mode("AUTO.RTL", px4_mode(4, 5), "rtl", False),
        Mode("AUTO.LAND", px4_mode(4, 6), "land", False),
        Mode("OFFBOARD", px4_mode(6), "guided", True),
        Mode("STABILIZED", px4_mode(7), "manual", True),
    ),
    initial_mode="AUTO.LOITER",
    guided_mode="OFFBOARD",
    hold_mode="AUTO.LOITER",
    after_takeoff="AUTO.LOITER",
    setpoint_timeout=1.0,
    takeoff_needs_guided=False,
)

FLAVOURS = {"ardupilot": ARDUPILOT, "px4": PX4}
