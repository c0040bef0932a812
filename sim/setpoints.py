"""SET_POSITION_TARGET_LOCAL_NED decoding: type mask and frame -> an ENU target, or why not.

type_mask bits mean "ignore this field": X 1, Y 2, Z 4, VX 8, VY 16, VZ 32, AX 64, AY 128,
AZ 256, FORCE 512, YAW 1024, YAW_RATE 2048. Supported: position (bits 1|2|4 clear), velocity
(8|16|32 clear) or both (velocity as feed-forward); acceleration must be ignored (all of 64|128|256
set), which makes the FORCE bit meaningless (MAVProxy's `velocity` sends 4039 with it set).
Position bits must be all clear or all set, and so must velocity bits.
Frames: LOCAL_NED 1 (positions from the vehicle's home), LOCAL_OFFSET_NED 7 (from where it is),
BODY_NED 8 / BODY_OFFSET_NED 9 (offsets and velocities rotated by the heading psi:
  east = x sin psi + y cos psi,  north = x cos psi - y sin psi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

POS_BITS, VEL_BITS, ACC_BITS = 0x7, 0x38, 0x1C0
FORCE_BIT, YAW_BIT, YAW_RATE_BIT = 0x200, 0x400, 0x800
LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED = 1, 7, 8, 9


@dataclass(frozen=True)
class Target:
    kind: str                                   # "velocity" | "position" | "position+velocity"
    position: tuple[float, float, float] | None  # ENU, common frame
    velocity: tuple[float, float, float] | None  # ENU
    yaw: float | None                            # heading, rad clockwise from north
    yaw_rate: float | None                       # rad/s


def decode(msg, frames: tuple[int, ...], pos_enu, home_enu, heading: float) -> Target | str:
    """The target a setpoint asks for, or a string saying why it is ignored."""
    mask = int(msg.type_mask)
    if mask & ACC_BITS != ACC_BITS:
        return f"unsupported type_mask {mask}: acceleration setpoints"
    pos_bits, vel_bits = mask & POS_BITS, mask & VEL_BITS
    if pos_bits not in (0, POS_BITS) or vel_bits not in (0, VEL_BITS):
        return f"unsupported type_mask {mask}: partial position/velocity axes"
    use_pos, use_vel = pos_bits == 0, vel_bits == 0
    if not (use_pos or use_vel):
        return f"unsupported type_mask {mask}: neither position nor velocity"
    frame = int(msg.coordinate_frame)
    if frame not in frames:
        return f"unsupported frame {frame} (supported: {', '.join(map(str, frames))})"
    use_yaw, use_rate = not mask & YAW_BIT, not mask & YAW_RATE_BIT
    values = []
    if use_pos:
        values += [msg.x, msg.y, msg.z]
    if use_vel:
        values += [msg.vx, msg.vy, msg.vz]
    if use_yaw:
        values.append(msg.yaw)
    if use_rate:
        values.append(msg.yaw_rate)
    if not all(math.isfinite(v) for v in values):
        return "a used field is NaN or infinite"

    body = frame in (BODY_NED, BODY_OFFSET_NED)
    s, c = math.sin(heading), math.cos(heading)

    def enu(x: float, y: float, z: float) -> tuple[float, float, float]:
        if body:
            return (x * s + y * c, x * c - y * s, -z)
        return (y, x, -z)

    position = velocity = None
    if use_pos:
        e, n, u = enu(msg.x, msg.y, msg.z)
        ref = home_enu if frame == LOCAL_NED else pos_enu
        position = (ref[0] + e, ref[1] + n, ref[2] + u)
    if use_vel:
        velocity = enu(msg.vx, msg.vy, msg.vz)
    yaw = None
    if use_yaw:
        yaw = (msg.yaw + (heading if body else 0.0)) % (2 * math.pi)
    kind = "position+velocity" if use_pos and use_vel else ("position" if use_pos else "velocity")
    return Target(kind, position, velocity, yaw, msg.yaw_rate if use_rate and not use_yaw else None)
