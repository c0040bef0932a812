"""A small autopilot parameter set (served over the PARAM protocol) and what each one drives.

Units follow the real autopilots: ArduPilot speeds in cm/s, PX4 in m/s. Changing a parameter with
PARAM_SET takes effect at once (apply() copies it into the vehicle's limits and timeouts).
"""

from __future__ import annotations

ARDUPILOT_PARAMS: dict[str, float] = {
    "SYSID_THISMAV": 1.0,
    "FRAME_CLASS": 1.0,          # quad
    "GUID_TIMEOUT": 3.0,         # s without a velocity setpoint before GUIDED stops
    "DISARM_DELAY": 10.0,        # s armed on the ground before auto-disarm (0 = never)
    "LAND_SPEED": 50.0,          # cm/s final descent
    "LAND_DISARM_DELAY": 1.0,    # s after touchdown in LAND before disarming (emulator)
    "RTL_ALT": 1500.0,           # cm above home
    "WPNAV_SPEED": 500.0,        # cm/s horizontal limit
    "WPNAV_SPEED_UP": 250.0,
    "WPNAV_SPEED_DN": 150.0,
    "PILOT_TKOFF_ALT": 0.0,
    "FS_GCS_ENABLE": 0.0,
    "BATT_CAPACITY": 5000.0,     # mAh
}

PX4_PARAMS: dict[str, float] = {
    "MAV_SYS_ID": 1.0,
    "COM_OF_LOSS_T": 1.0,        # s without an offboard setpoint before the failsafe (hold)
    "COM_DISARM_PRFLT": 10.0,    # s armed on the ground before auto-disarm
    "COM_DISARM_LAND": 2.0,      # s after touchdown before disarming
    "MIS_TAKEOFF_ALT": 2.5,      # m
    "MPC_XY_VEL_MAX": 5.0,       # m/s (real default 12)
    "MPC_Z_VEL_MAX_UP": 2.5,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_LAND_SPEED": 0.7,
    "RTL_RETURN_ALT": 15.0,
    "BAT1_CAPACITY": 5000.0,
}


def defaults(flavour: str, sysid: int) -> dict[str, float]:
    params = dict(ARDUPILOT_PARAMS if flavour == "ardupilot" else PX4_PARAMS)
    params["SYSID_THISMAV" if flavour == "ardupilot" else "MAV_SYS_ID"] = float(sysid)
    return params


def apply(flavour: str, params: dict[str, float], fleet, i: int) -> dict[str, float]:
    """Copy parameters into vehicle i's limits; returns the timing values the autopilot uses."""
    if flavour == "ardupilot":
        fleet.vmax_xy[i] = params["WPNAV_SPEED"] / 100.0
        fleet.vmax_up[i] = params["WPNAV_SPEED_UP"] / 100.0
        fleet.vmax_dn[i] = params["WPNAV_SPEED_DN"] / 100.0
        fleet.land_speed[i] = params["LAND_SPEED"] / 100.0
        fleet.battery_capacity_mah[i] = max(params["BATT_CAPACITY"], 1.0)
        return {"setpoint_timeout": params["GUID_TIMEOUT"],
                "disarm_delay": params["DISARM_DELAY"],
                "land_disarm": params["LAND_DISARM_DELAY"],
                "rtl_alt": params["RTL_ALT"] / 100.0,
                "takeoff_alt": 0.0}
    fleet.vmax_xy[i] = params["MPC_XY_VEL_MAX"]
    fleet.vmax_up[i] = params["MPC_Z_VEL_MAX_UP"]
    fleet.vmax_dn[i] = params["MPC_Z_VEL_MAX_DN"]
    fleet.land_speed[i] = params["MPC_LAND_SPEED"]
    fleet.battery_capacity_mah[i] = max(params["BAT1_CAPACITY"], 1.0)
    return {"setpoint_timeout": params["COM_OF_LOSS_T"],
            "disarm_delay": params["COM_DISARM_PRFLT"],
            "land_disarm": params["COM_DISARM_LAND"],
            "rtl_alt": params["RTL_RETURN_ALT"],
            "takeoff_alt": params["MIS_TAKEOFF_ALT"]}
