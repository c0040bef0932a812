"""Periodic telemetry: which messages stream, at what default rate, and their payloads.

Each vehicle's local NED frame has its origin at the vehicle's home (as on a real autopilot, whose
EKF origin is where it booted): x = north - home_n, y = east - home_e, z = -(up - home_u).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.frames import BatchPacker, MessageSpec

# SYS_STATUS sensor bits, only what the emulated vehicle has: 3D gyro, accel and magnetometer,
# barometer, GPS, AHRS, battery monitor, motor outputs, and the pre-arm check (it always passes).
# The control loops (angular rate, attitude, yaw, altitude, horizontal position) are present and
# enabled while armed, as ArduPilot reports them. No geofence, RC receiver, optical flow, terrain
# or logging: their bits stay clear, so no client announces a fence that does not exist.
SENSORS = 0x01 | 0x02 | 0x04 | 0x08 | 0x20 | 0x200000 | 0x2000000 | 0x8000 | 0x10000000
CONTROLS = 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000

LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4


@dataclass(frozen=True)
class Stream:
    """A periodic message with its default rates (Hz) on the offboard and the GCS link."""

    name: str
    message_class: type
    offboard_hz: float
    gcs_hz: float


STREAMS = (
    Stream("HEARTBEAT", mav.MAVLink_heartbeat_message, 1.0, 1.0),
    Stream("SYS_STATUS", mav.MAVLink_sys_status_message, 1.0, 1.0),
    Stream("EXTENDED_SYS_STATE", mav.MAVLink_extended_sys_state_message, 2.0, 1.0),
    Stream("LOCAL_POSITION_NED", mav.MAVLink_local_position_ned_message, 50.0, 5.0),
    Stream("GLOBAL_POSITION_INT", mav.MAVLink_global_position_int_message, 10.0, 5.0),
    Stream("ATTITUDE", mav.MAVLink_attitude_message, 20.0, 5.0),
    Stream("POSITION_TARGET_LOCAL_NED", mav.MAVLink_position_target_local_ned_message, 10.0, 1.0),
    Stream("HOME_POSITION", mav.MAVLink_home_position_message, 0.2, 0.2),
    Stream("GPS_RAW_INT", mav.MAVLink_gps_raw_int_message, 1.0, 2.0),
    Stream("VFR_HUD", mav.MAVLink_vfr_hud_message, 0.0, 4.0),
    Stream("BATTERY_STATUS", mav.MAVLink_battery_status_message, 0.5, 0.5),
    Stream("MISSION_CURRENT", mav.MAVLink_mission_current_message, 1.0, 1.0),
)
TELEMETRY = {s.name: s for s in STREAMS}
BY_ID = {s.message_class.id: k for k, s in enumerate(STREAMS)}
PACKERS = [BatchPacker(MessageSpec.of(s.message_class)) for s in STREAMS]


class Reporter:
    """Fills payload arrays for a subset of vehicles from the fleet and autopilot state."""

    def __init__(self, fleet, state, origin, noise_sigma: np.ndarray, rng) -> None:
        self.fleet = fleet
        self.state = state  # autopilot arrays (sim.autopilot.AutopilotState)
        self.origin = origin
        self.noise = noise_sigma
        self.rng = rng

    def local(self, idx: np.ndarray, noisy: bool = True):
        f = self.fleet
        rel = f.pos[idx] - f.home[idx]
        sigma = self.noise[idx]
        if noisy and sigma.any():
            rel = rel + self.rng.normal(size=rel.shape) * sigma[:, None]
        return rel

    def build(self, k: int, idx: np.ndarray, boot_ms: int) -> np.ndarray:
        f, s = self.fleet, self.state
        p = PACKERS[k].payload(idx.size)
        name = STREAMS[k].name
        if name == "HEARTBEAT":
            p["custom_mode"] = s.custom_mode[idx]
            p["type"] = 2
            p["autopilot"] = s.autopilot
            p["base_mode"] = s.base_mode[idx]
            p["system_status"] = np.where(f.armed[idx], 4, 3)
            p["mavlink_version"] = 3
        elif name == "LOCAL_POSITION_NED":
            rel = self.local(idx)
            p["time_boot_ms"] = boot_ms
            p["x"], p["y"], p["z"] = rel[:, 1], rel[:, 0], -rel[:, 2]
            v = f.gvel[idx]
            p["vx"], p["vy"], p["vz"] = v[:, 1], v[:, 0], -v[:, 2]
        elif name == "GLOBAL_POSITION_INT":
            rel = self.local(idx)
            absolute = rel + f.home[idx]
            lat, lon, alt = self.origin.to_global(absolute[:, 0], absolute[:, 1], absolute[:, 2])
            v = f.gvel[idx]
            p["time_boot_ms"] = boot_ms
            p["lat"] = np.round(lat * 1e7)
            p["lon"] = np.round(lon * 1e7)
            p["alt"] = np.round(alt * 1000)
            p["relative_alt"] = np.round(rel[:, 2] * 1000)
            p["vx"] = np.round(v[:, 1] * 100)
            p["vy"] = np.round(v[:, 0] * 100)
            p["vz"] = np.round(-v[:, 2] * 100)
            p["hdg"] = np.round(np.degrees(f.yaw[idx]) * 100) % 36000
        elif name == "ATTITUDE":
            p["time_boot_ms"] = boot_ms
            p["roll"] = f.roll[idx]
            p["pitch"] = f.pitch[idx]
            p["yaw"] = np.angle(np.exp(1j * f.yaw[idx]))
            p["yawspeed"] = f.yaw_rate[idx]
        elif name == "SYS_STATUS":
            volts, amps, remaining = f.battery()
            p["onboard_control_sensors_present"] = SENSORS | CONTROLS
            p["onboard_control_sensors_enabled"] = SENSORS | np.where(f.armed[idx], CONTROLS, 0)
            p["onboard_control_sensors_health"] = SENSORS | CONTROLS
            p["load"] = 200
            p["errors_comm"] = np.minimum(s.comm_errors[idx], 65535)
            p["drop_rate_comm"] = s.comm_drop_rate[idx]
            p["voltage_battery"] = np.round(volts[idx] * 1000)
            p["current_battery"] = np.round(amps[idx] * 100)
            p["battery_remaining"] = np.round(remaining[idx])
        elif name == "EXTENDED_SYS_STATE":
            p["landed_state"] = landed_state(f, idx)
        elif name == "POSITION_TARGET_LOCAL_NED":
            rel = f.p_sp[idx] - f.home[idx]
            p["time_boot_ms"] = boot_ms
            p["coordinate_frame"] = 1
            p["type_mask"] = s.sp_type_mask[idx]
            p["x"], p["y"], p["z"] = rel[:, 1], rel[:, 0], -rel[:, 2]
            v = f.v_sp[idx]
            p["vx"], p["vy"], p["vz"] = v[:, 1], v[:, 0], -v[:, 2]
            p["yaw"] = np.nan_to_num(np.angle(np.exp(1j * f.yaw_sp[idx])))
            p["yaw_rate"] = np.nan_to_num(f.yaw_rate_sp[idx])
        elif name == "GPS_RAW_INT":
            rel = self.local(idx)
            absolute = rel + f.home[idx]
            lat, lon, alt = self.origin.to_global(absolute[:, 0], absolute[:, 1], absolute[:, 2])
            v = f.gvel[idx]
            p["time_usec"] = boot_ms * 1000
            p["lat"] = np.round(lat * 1e7)
            p["lon"] = np.round(lon * 1e7)
            p["alt"] = np.round(alt * 1000)
            p["eph"], p["epv"] = 80, 120
            p["vel"] = np.round(np.hypot(v[:, 0], v[:, 1]) * 100)
            p["cog"] = np.round(np.degrees(np.arctan2(v[:, 0], v[:, 1])) * 100) % 36000
            p["fix_type"] = 3  # 3D fix
            p["satellites_visible"] = 14
        elif name == "VFR_HUD":
            v = f.gvel[idx]
            p["groundspeed"] = np.hypot(v[:, 0], v[:, 1])
            p["airspeed"] = p["groundspeed"]
            p["alt"] = self.origin.alt + f.pos[idx, 2]
            p["climb"] = v[:, 2]
            p["heading"] = np.round(np.degrees(f.yaw[idx])).astype(int) % 360
            p["throttle"] = np.where(f.armed[idx] & ~f.landed[idx], 50, 0)
        elif name == "BATTERY_STATUS":
            volts, amps, remaining = f.battery()
            cells = np.full((idx.size, 10), 65535, np.uint16)
            cells[:, 0] = np.round(volts[idx] * 1000)
            p["voltages"] = cells
            p["voltages_ext"] = 0
            p["current_battery"] = np.round(amps[idx] * 100)
            p["current_consumed"] = np.round(f.battery_used_mah[idx])
            p["energy_consumed"] = -1
            p["temperature"] = 32767
            p["battery_function"] = 1
            p["type"] = 1  # LiPo
            p["battery_remaining"] = np.round(remaining[idx])
            p["charge_state"] = 1
        elif name == "HOME_POSITION":
            h = s.home[idx]
            lat, lon, alt = self.origin.to_global(h[:, 0], h[:, 1], h[:, 2])
            p["latitude"] = np.round(lat * 1e7)
            p["longitude"] = np.round(lon * 1e7)
            p["altitude"] = np.round(alt * 1000)
            rel = h - f.home[idx]  # in the vehicle's LOCAL_NED frame (origin where it booted)
            p["x"], p["y"], p["z"] = rel[:, 1], rel[:, 0], -rel[:, 2]
            p["q"] = (1.0, 0.0, 0.0, 0.0)
            p["time_usec"] = boot_ms * 1000
        elif name == "MISSION_CURRENT":
            p["seq"] = s.mission_seq[idx]
            p["total"] = s.mission_total[idx]
            p["mission_state"] = s.mission_state[idx]
            p["mission_mode"] = s.mission_mode[idx]
        return p


def landed_state(f, idx: np.ndarray) -> np.ndarray:
    from sim.physics import LAND

    out = np.full(idx.size, LANDED_IN_AIR, np.uint8)
    out[f.taking_off[idx]] = LANDED_TAKEOFF
    out[f.ctrl[idx] == LAND] = LANDED_LANDING
    out[f.landed[idx]] = LANDED_ON_GROUND
    return out
