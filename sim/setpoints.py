"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoding: type mask and frame -> an ENU target,
or the reason it is refused.

type_mask bits mean "ignore this field": X 1, Y 2, Z 4, VX 8, VY 16, VZ 32, AX 64, AY 128,
AZ 256, FORCE 512, YAW 1024, YAW_RATE 2048. Position, velocity and acceleration bits are each
all-clear (used) or all-set (ignored); partial axes are refused. The combinations accepted are
the ones the flavour's guided/offboard controller takes:
  ArduPilot Copter (GCS_MAVLink_Copter.cpp): position; velocity; acceleration; velocity +
    acceleration; position + velocity (+ acceleration as feed-forward on LOCAL_NED; on
    GLOBAL_INT the acceleration is ignored). Position + acceleration without velocity is refused.
  PX4 offboard: any non-empty combination of position, velocity and acceleration (the higher
    derivatives act as feed-forward).
An acceleration used together with the FORCE bit (a force setpoint) is refused by both.
Frames, LOCAL_NED message: LOCAL_NED 1 (positions from the vehicle's home), LOCAL_OFFSET_NED 7
(from where it is), BODY_NED 8 / BODY_OFFSET_NED 9 (offsets, velocities and accelerations
rotated by the heading psi: east = x sin psi + y cos psi, north = x cos psi - y sin psi).
GLOBAL_INT message: lat_int/lon_int in 1e-7 degrees, alt in metres above mean sea level
(GLOBAL_INT 5) or above home (GLOBAL_RELATIVE_ALT_INT 6; GLOBAL_TERRAIN_ALT_INT 11 is treated as
relative: the emulated ground is flat at home altitude); velocities and accelerations NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

POS_BITS, VEL_BITS, ACC_BITS = 0x7, 0x38, 0x1C0
FORCE_BIT, YAW_BIT, YAW_RATE_BIT = 0x200, 0x400, 0x800
LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED = 1, 7, 8, 9
GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT = 5, 6, 11
GLOBAL_FRAMES = (GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT)

Vec = tuple[float, float, float]


@dataclass(frozen=True)
class Target:
    kind: str                  # "position", "velocity", "acceleration" joined by "+"
    position: Vec | None       # ENU, common frame
    velocity: Vec | None       # ENU
    yaw: float | None          # heading, rad clockwise from north
    yaw_rate: float | None     # rad/s
    acceleration: Vec | None = None  # ENU m/s^2


def _parts(msg, px4: bool, global_msg: bool) -> tuple[bool, bool, bool] | str:
    """Which of position, velocity, acceleration are used, or why the mask is refused."""
    mask = int(msg.type_mask)
    bits = (mask & POS_BITS, mask & VEL_BITS, mask & ACC_BITS)
    full = (POS_BITS, VEL_BITS, ACC_BITS)
    if any(b not in (0, f) for b, f in zip(bits, full, strict=True)):
        return f"unsupported type_mask {mask}: partial position/velocity/acceleration axes"
    use_pos, use_vel, use_acc = (b == 0 for b in bits)
    if use_acc and mask & FORCE_BIT:
        return f"unsupported type_mask {mask}: force setpoints"
    if not (use_pos or use_vel or use_acc):
        return f"unsupported type_mask {mask}: no position, velocity or acceleration"
    if not px4 and use_pos and use_acc and not use_vel:
        return f"unsupported type_mask {mask}: position with acceleration needs velocity"
    if not px4 and global_msg and use_pos and use_vel:
        use_acc = False  # Copter's global position+velocity target has no acceleration term
    return use_pos, use_vel, use_acc


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def decode(msg, frames: tuple[int, ...], pos_enu, home_enu, heading: float,
           px4: bool = False) -> Target | str:
    """The target a SET_POSITION_TARGET_LOCAL_NED asks for, or a string saying why not."""
    parts = _parts(msg, px4, global_msg=False)
    if isinstance(parts, str):
        return parts
    use_pos, use_vel, use_acc = parts
    frame = int(msg.coordinate_frame)
    if frame not in frames:
        return f"unsupported frame {frame} (supported: {', '.join(map(str, frames))})"
    mask = int(msg.type_mask)
    use_yaw, use_rate = not mask & YAW_BIT, not mask & YAW_RATE_BIT
    values = []
    if use_pos:
        values += [msg.x, msg.y, msg.z]
    if use_vel:
        values += [msg.vx, msg.vy, msg.vz]
    if use_acc:
        values += [msg.afx, msg.afy, msg.afz]
    if use_yaw:
        values.append(msg.yaw)
    if use_rate:
        values.append(msg.yaw_rate)
    if not _finite(values):
        return "a used field is NaN or infinite"

    body = frame in (BODY_NED, BODY_OFFSET_NED)
    s, c = math.sin(heading), math.cos(heading)

    def enu(x: float, y: float, z: float) -> Vec:
        if body:
            return (x * s + y * c, x * c - y * s, -z)
        return (y, x, -z)

    position = velocity = acceleration = None
    if use_pos:
        e, n, u = enu(msg.x, msg.y, msg.z)
        ref = home_enu if frame == LOCAL_NED else pos_enu
        position = (ref[0] + e, ref[1] + n, ref[2] + u)
    if use_vel:
        velocity = enu(msg.vx, msg.vy, msg.vz)
    if use_acc:
        acceleration = enu(msg.afx, msg.afy, msg.afz)
    yaw = None
    if use_yaw:
        yaw = (msg.yaw + (heading if body else 0.0)) % (2 * math.pi)
    return Target(_kind(use_pos, use_vel, use_acc), position, velocity, yaw,
                  msg.yaw_rate if use_rate and not use_yaw else None, acceleration)


def decode_global(msg, to_local, home_enu, px4: bool = False) -> Target | str:
    """The target a SET_POSITION_TARGET_GLOBAL_INT asks for, or why not.

    to_local(lat_deg, lon_deg, alt_amsl) -> (east, north, up) of the common frame."""
    parts = _parts(msg, px4, global_msg=True)
    if isinstance(parts, str):
        return parts
    use_pos, use_vel, use_acc = parts
    frame = int(msg.coordinate_frame)
    if frame not in GLOBAL_FRAMES:
        return (f"unsupported frame {frame} for SET_POSITION_TARGET_GLOBAL_INT (supported: "
                f"{', '.join(map(str, GLOBAL_FRAMES))})")
    mask = int(msg.type_mask)
    use_yaw, use_rate = not mask & YAW_BIT, not mask & YAW_RATE_BIT
    values = []
    if use_pos:
        values.append(msg.alt)
        if not (-90e7 <= msg.lat_int <= 90e7 and -180e7 <= msg.lon_int <= 180e7):
            return f"latitude/longitude {msg.lat_int}, {msg.lon_int} out of range"
    if use_vel:
        values += [msg.vx, msg.vy, msg.vz]
    if use_acc:
        values += [msg.afx, msg.afy, msg.afz]
    if use_yaw:
        values.append(msg.yaw)
    if use_rate:
        values.append(msg.yaw_rate)
    if not _finite(values):
        return "a used field is NaN or infinite"
    position = velocity = acceleration = None
    if use_pos:
        e, n, _ = to_local(msg.lat_int * 1e-7, msg.lon_int * 1e-7, 0.0)
        if frame == GLOBAL_INT:
            _, _, u = to_local(0.0, 0.0, float(msg.alt))
        else:
            u = home_enu[2] + float(msg.alt)
        position = (float(e), float(n), float(u))
    if use_vel:
        velocity = (msg.vy, msg.vx, -msg.vz)
    if use_acc:
        acceleration = (msg.afy, msg.afx, -msg.afz)
    yaw = msg.yaw % (2 * math.pi) if use_yaw else None
    return Target(_kind(use_pos, use_vel, use_acc), position, velocity, yaw,
                  msg.yaw_rate if use_rate and not use_yaw else None, acceleration)


def _kind(use_pos: bool, use_vel: bool, use_acc: bool) -> str:
    return "+".join(k for k, on in (("position", use_pos), ("velocity", use_vel),
                                    ("acceleration", use_acc)) if on)
