"""Typed autopilot parameters: the set each flavour serves, their wire encoding, checked writes,
and what each one drives in the emulator.

Every parameter has the type its real stack declares (ArduPilot AP_Int8/16/32 and AP_Float;
PX4 INT32 and FLOAT). On the wire, PARAM_VALUE.param_value is a float32:
  ArduPilot  "C cast": the number itself (an INT16 of 1500 is sent as 1500.0);
  PX4        "bytewise": an INT32's four bytes reinterpreted as a float32.
PARAM_SET is checked against the declared type before anything changes:
  ArduPilot ignores the message's param_type (MAVProxy and Mission Planner send REAL32 for every
    parameter, as the C-cast convention allows) and checks the value: an integer parameter takes
    only a whole number inside its type's range;
  PX4 requires param_type to be the declared one (INT32 or REAL32), then decodes the value.
A refused write changes nothing; the reply is the PARAM_VALUE of the unchanged value (which is how
the PARAM protocol tells a client its write failed) and a STATUSTEXT saying why.
Values a parameter's `apply` would make unsafe (a negative timeout, a zero speed) are clamped to
`lo..hi` where they take effect, as the real controllers constrain their inputs; the stored value
stays what was written. Parameters with no `drives` are served and stored (clients read them at
connect) but change nothing in the emulator; a write to one says so in a STATUSTEXT.
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path

UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
INT_RANGE = {UINT8: (0, 255), INT8: (-128, 127), UINT16: (0, 65535), INT16: (-32768, 32767),
             UINT32: (0, 2**32 - 1), INT32: (-2**31, 2**31 - 1)}
TYPE_NAME = {UINT8: "UINT8", INT8: "INT8", UINT16: "UINT16", INT16: "INT16", UINT32: "UINT32",
             INT32: "INT32", REAL32: "REAL32"}


@dataclass(frozen=True)
class Spec:
    name: str
    type: int
    default: float
    drives: str = ""          # what it changes in the emulator ("" = stored only)
    lo: float = -math.inf     # where it takes effect, the value is clamped to lo..hi
    hi: float = math.inf
    read_only: bool = False


ARDUPILOT: tuple[Spec, ...] = (
    Spec("FORMAT_VERSION", INT16, 120, read_only=True),
    Spec("SYSID_THISMAV", INT16, 1, "the vehicle's MAVLink system id (set by the layout)",
         read_only=True),
    Spec("SYSID_MYGCS", INT16, 255),
    Spec("FRAME_CLASS", INT8, 1),                 # 1 quad
    Spec("FRAME_TYPE", INT8, 1),                  # 1 X
    Spec("ARMING_CHECK", INT32, 1),
    Spec("BATT_MONITOR", INT8, 4),                # analog voltage and current
    Spec("BATT_CAPACITY", INT32, 5000, "battery capacity, mAh", 1, 1e6),
    Spec("GUID_TIMEOUT", REAL32, 3.0, "s without a setpoint before GUIDED stops", 0.1, 3600),
    Spec("DISARM_DELAY", INT8, 10, "s armed on the ground before auto-disarm (0 = never)", 0),
    Spec("PILOT_TKOFF_ALT", REAL32, 0.0),
    Spec("FS_GCS_ENABLE", INT8, 0),
    Spec("LAND_SPEED", INT16, 50, "cm/s final descent below LAND_ALT_LOW", 30, 200),
    Spec("LAND_SPEED_HIGH", INT16, 0, "cm/s descent above LAND_ALT_LOW (0 = WPNAV_SPEED_DN)",
         0, 500),
    Spec("LAND_ALT_LOW", INT16, 1000, "cm: the height where the descent slows", 100, 10000),
    Spec("MIS_TOTAL", INT16, 0, "number of mission items (home included)", read_only=True),
    Spec("MIS_RESTART", INT8, 0, "AUTO re-entry: 0 resume the mission, 1 restart it", 0, 1),
    Spec("RTL_ALT", INT32, 1500, "cm above home RTL climbs to", 30, 300000),
    Spec("RTL_ALT_FINAL", INT16, 0, "cm above home RTL descends to (0 = land)", 0, 100000),
    Spec("RTL_CLIMB_MIN", INT16, 0, "cm RTL climbs at least", 0, 3000),
    Spec("RTL_LOIT_TIME", INT32, 5000, "ms RTL waits above home before descending", 0, 600000),
    Spec("RTL_SPEED", INT16, 0, "cm/s RTL horizontal speed (0 = WPNAV_SPEED)", 0, 2000),
    Spec("WPNAV_SPEED", REAL32, 500.0, "cm/s horizontal speed limit", 20, 2000),
    Spec("WPNAV_SPEED_UP", REAL32, 250.0, "cm/s climb limit", 10, 1000),
    Spec("WPNAV_SPEED_DN", REAL32, 150.0, "cm/s descent limit", 10, 500),
    Spec("WPNAV_RADIUS", REAL32, 200.0, "cm: a waypoint counts as reached within it", 5, 1000),
)

PX4: tuple[Spec, ...] = (
    Spec("MAV_SYS_ID", INT32, 1, "the vehicle's MAVLink system id (set by the layout)",
         read_only=True),
    Spec("MAV_TYPE", INT32, 2),                       # quadrotor
    Spec("SYS_AUTOSTART", INT32, 4001),               # generic quadcopter
    Spec("SYS_HITL", INT32, 0),
    Spec("CAL_ACC0_ID", INT32, 1310988),
    Spec("CAL_GYRO0_ID", INT32, 1310988),
    Spec("CAL_MAG0_ID", INT32, 197388),
    Spec("COM_RC_IN_MODE", INT32, 1),                 # no RC: joystick/none
    Spec("COM_OF_LOSS_T", REAL32, 1.0, "s without an offboard setpoint before the failsafe",
         0.1, 60),
    Spec("COM_OBL_RC_ACT", INT32, 0),
    Spec("NAV_DLL_ACT", INT32, 0),
    Spec("COM_DISARM_PRFLT", REAL32, 10.0, "s armed on the ground before auto-disarm (<=0 never)"),
    Spec("COM_DISARM_LAND", REAL32, 2.0, "s after touchdown before disarming", 0, 20),
    Spec("MIS_TAKEOFF_ALT", REAL32, 2.5, "m: default and minimum take-off height", 0, 1000),
    Spec("NAV_ACC_RAD", REAL32, 2.0, "m: default waypoint acceptance radius", 0.05, 200),
    Spec("NAV_MC_ALT_RAD", REAL32, 0.8, "m: vertical waypoint acceptance", 0.05, 200),
    Spec("MPC_XY_VEL_MAX", REAL32, 5.0, "m/s horizontal speed limit", 0.2, 20),
    Spec("MPC_XY_CRUISE", REAL32, 5.0, "m/s horizontal speed in missions and RTL", 0.2, 20),
    Spec("MPC_Z_VEL_MAX_UP", REAL32, 2.5, "m/s climb limit", 0.1, 8),
    Spec("MPC_Z_VEL_MAX_DN", REAL32, 1.5, "m/s descent limit (and the landing's fast phase)",
         0.1, 4),
    Spec("MPC_LAND_SPEED", REAL32, 0.7, "m/s final descent", 0.1, 4),
    Spec("MPC_LAND_ALT1", REAL32, 10.0, "m: above it the landing descends at MPC_Z_VEL_MAX_DN",
         0, 122),
    Spec("MPC_LAND_ALT2", REAL32, 5.0, "m: below it the landing descends at MPC_LAND_SPEED",
         0, 122),
    Spec("RTL_RETURN_ALT", REAL32, 15.0, "m above home RTL climbs to", 0, 1000),
    Spec("RTL_LAND_DELAY", REAL32, 0.0, "s RTL waits above home before landing", 0, 600),
    Spec("BAT1_CAPACITY", REAL32, 5000.0, "battery capacity, mAh", 1, 1e6),
    Spec("BAT1_N_CELLS", INT32, 4),
)
TABLES = {"ardupilot": ARDUPILOT, "px4": PX4}
SYSID_PARAM = {"ardupilot": "SYSID_THISMAV", "px4": "MAV_SYS_ID"}


def table(flavour: str) -> dict[str, Spec]:
    return {s.name: s for s in TABLES[flavour]}


def wire_value(flavour: str, spec: Spec, value: float) -> float:
    """PARAM_VALUE.param_value for a stored value (C cast or PX4 bytewise)."""
    if spec.type == REAL32 or flavour != "px4":
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def check_set(flavour: str, spec: Spec, wire: float, param_type: int) -> float | str:
    """The value a PARAM_SET writes, or why it is refused."""
    if spec.read_only:
        return f"Param write denied ({spec.name})"
    if flavour == "px4":
        if param_type != spec.type:
            return (f"param types mismatch param: {spec.name} is {TYPE_NAME[spec.type]}, "
                    f"PARAM_SET says {TYPE_NAME.get(param_type, param_type)}")
        if spec.type == INT32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    if not math.isfinite(wire):
        return f"{spec.name}: value {wire} is not a finite number"
    if spec.type == REAL32:
        return float(struct.unpack("<f", struct.pack("<f", wire))[0])
    lo, hi = INT_RANGE[spec.type]
    if not float(wire).is_integer() or not lo <= wire <= hi:
        return (f"{spec.name} is {TYPE_NAME[spec.type]}: {wire:g} is not a whole number in "
                f"[{lo}, {hi}]")
    return float(wire)


class ParamStore:
    """One vehicle's parameter values (in table order), persisted to a JSON state file."""

    def __init__(self, flavour: str, sysid: int, overrides: dict[str, float],
                 state_file: Path | None) -> None:
        self.flavour = flavour
        self.specs = table(flavour)
        self.names = list(self.specs)
        self.index = {name: k for k, name in enumerate(self.names)}
        self.values = {s.name: float(s.default) for s in TABLES[flavour]}
        self.values[SYSID_PARAM[flavour]] = float(sysid)
        # run-config values are defaults (like SITL's --defaults file); saved values win
        self.values.update({k: float(v) for k, v in overrides.items() if k in self.values})
        self.state_file = state_file
        self.dirty = False
        self.load_problem = ""
        if state_file is not None:
            self._load()

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __len__(self) -> int:
        return len(self.values)

    def clamped(self, name: str) -> float:
        s = self.specs[name]
        return min(max(self.values[name], s.lo), s.hi)

    def set(self, name: str, value: float) -> None:
        if self.values[name] != value:
            self.values[name] = value
            self.dirty = True

    def set_internal(self, name: str, value: float) -> None:
        """A value the emulator owns (read-only to clients, never saved), e.g. MIS_TOTAL."""
        self.values[name] = float(value)

    def _saved(self) -> dict[str, float]:
        return {name: v for name, v in self.values.items()
                if not self.specs[name].read_only and v != self.specs[name].default}

    def _load(self) -> None:
        try:
            data = json.loads(self.state_file.read_text())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.load_problem = f"{self.state_file}: unreadable ({exc}); starting from defaults"
            return
        saved = data.get("params") if isinstance(data, dict) else None
        if not isinstance(saved, dict) or data.get("flavour") != self.flavour:
            self.load_problem = (f"{self.state_file}: not a {self.flavour} parameter file; "
                                 "starting from defaults")
            return
        skipped = []
        for name, value in saved.items():
            spec = self.specs.get(name)
            if spec is None or spec.read_only or not isinstance(value, int | float):
                skipped.append(name)
                continue
            checked = check_set("ardupilot", spec, float(value), spec.type)
            if isinstance(checked, str):
                skipped.append(name)
                continue
            self.values[name] = checked
        if skipped:
            self.load_problem = f"{self.state_file}: ignored {', '.join(sorted(skipped))}"

    def save(self) -> None:
        """Write the changed values (atomically) if anything changed since the last save."""
        if not self.dirty or self.state_file is None:
            return
        self.dirty = False
        path = self.state_file
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps({"flavour": self.flavour, "params": self._saved()},
                                      indent=1, sort_keys=True) + "\n")
            os.replace(tmp, path)
        except OSError:
            self.dirty = True  # try again at the next save


def apply(flavour: str, params: ParamStore, fleet, i: int) -> dict[str, float]:
    """Copy parameters into vehicle i's limits; returns the values the autopilot uses."""
    p = params.clamped
    if flavour == "ardupilot":
        speed = p("WPNAV_SPEED") / 100.0
        fleet.vmax_up[i] = p("WPNAV_SPEED_UP") / 100.0
        fleet.vmax_dn[i] = p("WPNAV_SPEED_DN") / 100.0
        fleet.land_speed[i] = p("LAND_SPEED") / 100.0
        high = p("LAND_SPEED_HIGH") / 100.0
        fleet.land_speed_high[i] = high if high > 0 else fleet.vmax_dn[i]
        fleet.land_alt_lo[i] = p("LAND_ALT_LOW") / 100.0
        fleet.land_alt_hi[i] = fleet.land_alt_lo[i] + 1e-3  # a step, as Copter's land_run
        fleet.battery_capacity_mah[i] = p("BATT_CAPACITY")
        rtl_speed = p("RTL_SPEED") / 100.0
        return {"setpoint_timeout": p("GUID_TIMEOUT"),
                "disarm_delay": p("DISARM_DELAY"),
                "land_disarm": 1.0,   # Copter's land detector needs ~1 s on the ground
                "rtl_alt": p("RTL_ALT") / 100.0,
                "rtl_alt_final": p("RTL_ALT_FINAL") / 100.0,
                "rtl_climb_min": p("RTL_CLIMB_MIN") / 100.0,
                "rtl_loiter": p("RTL_LOIT_TIME") / 1000.0,
                "rtl_speed": rtl_speed if rtl_speed > 0 else speed,
                "takeoff_alt": 0.0,
                "speed_limit": speed,
                "cruise": speed,
                "wp_radius": p("WPNAV_RADIUS") / 100.0,
                "wp_radius_z": p("WPNAV_RADIUS") / 100.0,
                "mission_restart": p("MIS_RESTART")}
    fleet.vmax_up[i] = p("MPC_Z_VEL_MAX_UP")
    fleet.vmax_dn[i] = p("MPC_Z_VEL_MAX_DN")
    fleet.land_speed[i] = p("MPC_LAND_SPEED")
    fleet.land_speed_high[i] = fleet.vmax_dn[i]
    fleet.land_alt_lo[i] = min(p("MPC_LAND_ALT2"), p("MPC_LAND_ALT1"))
    fleet.land_alt_hi[i] = max(p("MPC_LAND_ALT1"), fleet.land_alt_lo[i] + 1e-3)
    fleet.battery_capacity_mah[i] = p("BAT1_CAPACITY")
    cruise = min(p("MPC_XY_CRUISE"), p("MPC_XY_VEL_MAX"))
    return {"setpoint_timeout": p("COM_OF_LOSS_T"),
            "disarm_delay": max(p("COM_DISARM_PRFLT"), 0.0),
            "land_disarm": p("COM_DISARM_LAND"),
            "rtl_alt": p("RTL_RETURN_ALT"),
            "rtl_alt_final": 0.0,
            "rtl_climb_min": 0.0,
            "rtl_loiter": p("RTL_LAND_DELAY"),
            "rtl_speed": cruise,
            "takeoff_alt": p("MIS_TAKEOFF_ALT"),
            "speed_limit": p("MPC_XY_VEL_MAX"),
            "cruise": cruise,
            "wp_radius": p("NAV_ACC_RAD"),
            "wp_radius_z": p("NAV_MC_ALT_RAD"),
            "mission_restart": 0.0}
