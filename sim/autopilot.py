"""The autopilot of one vehicle at the message level: commands, modes, setpoints, failsafes.

It owns no physics: it writes what the controller tracks into the shared Fleet arrays (row i)
and answers every command addressed to it with a truthful COMMAND_ACK, as the real flavour does.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim import params as P
from sim import setpoints
from sim.flavours import Flavour, Mode
from sim.physics import IDLE, LAND, POS, VEL
from sim.telemetry import BY_ID

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_DISARM = 21196

CMD_ARM, CMD_TAKEOFF, CMD_LAND, CMD_RTL, CMD_SET_MODE = 400, 22, 21, 20, 176
CMD_LAND_START, CMD_CHANGE_SPEED, CMD_SET_INTERVAL, CMD_REQUEST = 189, 178, 511, 512
CMD_REQ_CAPS, CMD_GET_HOME = 520, 410


class AutopilotState:
    """Per-vehicle fields the telemetry needs, as arrays (one row per vehicle)."""

    def __init__(self, n: int, autopilot: int) -> None:
        self.autopilot = autopilot
        self.custom_mode = np.zeros(n, np.uint32)
        self.base_mode = np.zeros(n, np.uint8)
        self.sp_type_mask = np.full(n, 0x0FFF, np.uint16)


class Vehicle:
    """Vehicle i (0-based row) with MAVLink sysid `sysid`."""

    def __init__(self, i: int, sysid: int, flavour: Flavour, fleet, state: AutopilotState,
                 origin, io, param_overrides: dict[str, float]) -> None:
        self.i, self.sysid, self.flavour = i, sysid, flavour
        self.fleet, self.state, self.origin, self.io = fleet, state, origin, io
        self.params = P.defaults(flavour.name, sysid)
        self.params.update({k: v for k, v in param_overrides.items() if k in self.params})
        self.timing = P.apply(flavour.name, self.params, fleet, i)
        self.mode: Mode = flavour.by_name(flavour.initial_mode)
        self.last_setpoint = -math.inf   # monotonic time of the last setpoint (applied or stored)
        self.ground_since = time.monotonic()
        self.rtl_phase = 0
        self.takeoff_p7 = math.nan
        self.alive = True
        self.setpoints_applied = 0
        self.setpoints_ignored = 0
        self._update_mode_fields()

    # -- state --------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.fleet.armed[self.i])

    @property
    def landed(self) -> bool:
        return bool(self.fleet.landed[self.i])

    def _update_mode_fields(self) -> None:
        base = 1 | 16  # CUSTOM_MODE_ENABLED | STABILIZE_ENABLED
        if self.mode.behaviour in ("guided", "takeoff", "hold", "land", "rtl"):
            base |= 8  # GUIDED_ENABLED
        if self.armed:
            base |= 128
        self.state.base_mode[self.i] = base
        self.state.custom_mode[self.i] = self.mode.custom_mode

    def set_mode(self, mode: Mode, why: str) -> None:
        f, i = self.fleet, self.i
        previous = self.mode
        self.mode = mode
        f.taking_off[i] = mode.behaviour == "takeoff" and f.taking_off[i]
        self.rtl_phase = 0
        if mode.behaviour == "land":
            f.p_sp[i] = f.pos[i]
            f.ctrl[i] = LAND if not f.landed[i] else IDLE
        elif mode.behaviour == "rtl" and not f.landed[i]:
            self.rtl_phase = 1
            climb_to = max(f.pos[i, 2], f.home[i, 2] + self.timing["rtl_alt"])
            f.p_sp[i] = (f.pos[i, 0], f.pos[i, 1], climb_to)
            f.v_ff[i] = 0.0
            f.ctrl[i] = POS
        elif mode.behaviour != "takeoff":
            f.hold_here(i)
        f.yaw_sp[i] = np.nan
        f.yaw_rate_sp[i] = np.nan
        self.state.sp_type_mask[i] = 0x0FFF
        self._update_mode_fields()
        if previous is not mode:
            self.io.event(self.sysid, "mode", f"{previous.name} -> {mode.name} ({why})")
        self.io.heartbeat_now(i)

    def arm(self, on: bool, why: str) -> None:
        f, i = self.fleet, self.i
        if bool(f.armed[i]) == on:
            return
        f.armed[i] = on
        if not on:
            f.ctrl[i] = IDLE
            f.taking_off[i] = False
        else:
            f.hold_here(i)
        self.ground_since = time.monotonic()
        self._update_mode_fields()
        self.io.event(self.sysid, "armed" if on else "disarmed", why)
        self.io.heartbeat_now(i)

    # -- messages -----------------------------------------------------------------------
    def handle(self, msg, ep) -> None:
        kind = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.io.count_foreign(self.i)
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            comp = getattr(msg, "target_component", 0)
            if comp not in (0, 1):
                return
            if kind == "COMMAND_LONG":
                p = (msg.param1, msg.param2, msg.param3, msg.param4,
                     msg.param5, msg.param6, msg.param7)
            else:
                p = (msg.param1, msg.param2, msg.param3, msg.param4,
                     float(msg.x), float(msg.y), msg.z)
            result, text = self.command(int(msg.command), p, ep)
            self.io.send(ep, mav.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            if text:
                self.io.statustext(ep, self.i, text)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.on_setpoint(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self.setpoints_ignored += 1
            self.io.setpoint(self.sysid, msg, False, "SET_POSITION_TARGET_GLOBAL_INT unsupported")
        elif kind == "SET_MODE":
            mode = self._mode_from(msg.custom_mode, None)
            result, text = self.request_mode(mode) if mode else (DENIED, "unknown mode")
            self.io.send(ep, mav.MAVLink_command_ack_message(11, result, 0, 0,
                                                             msg.get_srcSystem(),
                                                             msg.get_srcComponent()))
        elif kind == "PARAM_REQUEST_LIST":
            for k, name in enumerate(self.params):
                self._param_value(ep, name, k)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.params)
            name = msg.param_id if msg.param_index < 0 else (
                names[msg.param_index] if msg.param_index < len(names) else None)
            if name in self.params:
                self._param_value(ep, name, names.index(name))
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name in self.params and math.isfinite(msg.param_value):
                self.params[name] = float(msg.param_value)
                self.timing = P.apply(self.flavour.name, self.params, self.fleet, self.i)
                self.io.event(self.sysid, "param", f"{name} = {msg.param_value:g}")
            if name in self.params:
                self._param_value(ep, name, list(self.params).index(name))
        elif kind == "MISSION_REQUEST_LIST":
            self.io.send(ep, mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.io.send(ep, mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))

    def _param_value(self, ep, name: str, index: int) -> None:
        self.io.send(ep, mav.MAVLink_param_value_message(
            name.encode(), self.params[name], mav.MAV_PARAM_TYPE_REAL32, len(self.params), index))

    def _mode_from(self, p2: float, p3: float | None) -> Mode | None:
        if not math.isfinite(p2):
            return None
        if self.flavour.name == "px4" and p3 is not None:
            sub = int(p3) if math.isfinite(p3) else 0
            return self.flavour.by_custom((int(p2) << 16) | (sub << 24))
        return self.flavour.by_custom(int(p2))

    # -- commands -----------------------------------------------------------------------
    def refusal(self) -> int:
        """The code each flavour answers a state-dependent refusal with."""
        return FAILED if self.flavour.name == "ardupilot" else TEMP_REJECTED

    def command(self, cmd: int, p: tuple, ep) -> tuple[int, str]:
        f, i = self.fleet, self.i
        if cmd == CMD_ARM:
            if p[0] == 1:
                if self.armed:
                    return ACCEPTED, ""
                if not self.mode.armable:
                    return self.refusal(), f"Arm: mode {self.mode.name} not armable"
                self.arm(True, "ARM_DISARM")
                return ACCEPTED, ""
            if p[0] == 0:
                if not self.armed:
                    return ACCEPTED, ""
                if not self.landed and p[1] != FORCE_DISARM:
                    return self.refusal(), "Disarm: vehicle is flying (use force 21196)"
                self.arm(False, "ARM_DISARM" + (" forced" if not self.landed else ""))
                return ACCEPTED, ""
            return DENIED, "ARM_DISARM: param1 must be 0 or 1"
        if cmd == CMD_SET_MODE:
            mode = self._mode_from(p[1], p[2])
            if mode is None:
                return DENIED, f"Mode change failed: unknown mode {p[1]:g}/{p[2]:g}"
            return self.request_mode(mode)
        if cmd == CMD_TAKEOFF:
            return self.takeoff(p[6])
        if cmd in (CMD_LAND, CMD_LAND_START):
            return self.request_mode(self._mode_of("land"))
        if cmd == CMD_RTL:
            return self.request_mode(self._mode_of("rtl"))
        if cmd == CMD_CHANGE_SPEED:
            if not math.isfinite(p[1]) or p[1] <= 0:
                return DENIED, "DO_CHANGE_SPEED: speed must be > 0"
            f.vmax_xy[i] = min(p[1], 20.0)
            return ACCEPTED, ""
        if cmd == CMD_SET_INTERVAL:
            return self.io.set_interval(i, ep, p[0], p[1])
        if cmd == CMD_REQUEST:
            return self.io.request_message(i, ep, p[0])
        if cmd == CMD_REQ_CAPS:
            return self.io.request_message(i, ep, 148)
        if cmd == CMD_GET_HOME:
            return self.io.request_message(i, ep, 242)
        return UNSUPPORTED, ""

    def _mode_of(self, behaviour: str) -> Mode:
        return next(m for m in self.flavour.modes if m.behaviour == behaviour)

    def request_mode(self, mode: Mode) -> tuple[int, str]:
        if mode is self.mode:
            return ACCEPTED, ""  # as the real ones: re-selecting the mode changes nothing
        if mode.behaviour == "guided" and self.flavour.name == "px4":
            if time.monotonic() - self.last_setpoint > self.timing["setpoint_timeout"]:
                return TEMP_REJECTED, "OFFBOARD rejected: no setpoints streaming"
        if mode.behaviour == "takeoff" and not self.armed:
            return TEMP_REJECTED, "Takeoff rejected: disarmed"
        if mode.behaviour == "takeoff":
            return self.takeoff(float("nan"))
        self.set_mode(mode, "commanded")
        return ACCEPTED, ""

    def takeoff(self, p7: float) -> tuple[int, str]:
        f, i = self.fleet, self.i
        if f.taking_off[i] and self.armed and (not math.isfinite(p7) or p7 == self.takeoff_p7):
            return ACCEPTED, ""  # a retransmission (lost or late ACK) of the climb under way
        if self.flavour.name == "ardupilot":
            if not self.armed:
                return FAILED, "Takeoff: disarmed"
            if self.mode.behaviour != "guided":
                return FAILED, f"Takeoff: mode {self.mode.name} is not GUIDED"
            if not self.landed:
                return FAILED, "Takeoff: already flying"
            if not math.isfinite(p7) or p7 <= 0 or p7 > 1000:
                return DENIED, f"Takeoff: altitude {p7:g} m must be in (0, 1000]"
            alt = p7
        else:
            if not self.armed:
                return TEMP_REJECTED, "Takeoff rejected: disarmed"
            if math.isfinite(p7):
                home_amsl = float(self.origin.alt + f.home[i, 2])
                alt = p7 - home_amsl
                if alt <= 0:
                    return DENIED, f"Takeoff: AMSL altitude {p7:g} is below home {home_amsl:.1f}"
            else:
                alt = self.timing["takeoff_alt"]
            if not self.landed:
                return TEMP_REJECTED, "Takeoff rejected: already flying"
            self.mode = self.flavour.by_name("AUTO.TAKEOFF")
            self._update_mode_fields()
            self.io.event(self.sysid, "mode", "-> AUTO.TAKEOFF (takeoff)")
        f.p_sp[i] = (f.pos[i, 0], f.pos[i, 1], f.home[i, 2] + alt)
        f.v_ff[i] = 0.0
        f.ctrl[i] = POS
        f.taking_off[i] = True
        self.takeoff_p7 = p7
        self.io.event(self.sysid, "takeoff", f"to {alt:.2f} m above home")
        self.io.heartbeat_now(i)
        return ACCEPTED, ""

    # -- setpoints ----------------------------------------------------------------------
    def on_setpoint(self, msg) -> None:
        f, i = self.fleet, self.i
        frames = (1, 7, 8, 9) if self.flavour.name == "ardupilot" else (1, 8)
        target = setpoints.decode(msg, frames, f.pos[i], f.home[i], float(f.yaw[i]))
        if isinstance(target, str):
            self.setpoints_ignored += 1
            self.io.setpoint(self.sysid, msg, False, target)
            return
        px4 = self.flavour.name == "px4"
        if px4:
            self.last_setpoint = time.monotonic()  # a stream counts even before OFFBOARD
        reason = ""
        if self.mode.behaviour != "guided":
            reason = f"mode {self.mode.name} is not {self.flavour.guided_mode}"
        elif not self.armed:
            reason = "disarmed"
        elif self.landed and not px4:
            reason = "landed: take off first (NAV_TAKEOFF)"
        if reason:
            self.setpoints_ignored += 1
            self.io.setpoint(self.sysid, msg, False, reason)
            return
        self.last_setpoint = time.monotonic()
        if target.velocity is not None and target.position is None:
            f.v_sp[i] = target.velocity
            f.ctrl[i] = VEL
        else:
            f.p_sp[i] = target.position
            f.v_ff[i] = target.velocity if target.velocity is not None else (0.0, 0.0, 0.0)
            f.v_sp[i] = f.v_ff[i]
            f.ctrl[i] = POS
        f.taking_off[i] = False
        f.yaw_sp[i] = target.yaw if target.yaw is not None else np.nan
        f.yaw_rate_sp[i] = target.yaw_rate if target.yaw_rate is not None else np.nan
        self.state.sp_type_mask[i] = int(msg.type_mask)
        self.setpoints_applied += 1
        self.io.setpoint(self.sysid, msg, True, target.kind)

    # -- periodic checks ----------------------------------------------------------------
    def tick(self, now: float) -> None:
        f, i = self.fleet, self.i
        timeout = self.timing["setpoint_timeout"]
        if self.mode.behaviour == "guided" and now - self.last_setpoint > timeout:
            if self.flavour.name == "px4" and self.armed:
                self.set_mode(self.flavour.by_name(self.flavour.hold_mode),
                              f"offboard setpoints lost for {timeout:g} s")
            elif f.ctrl[i] == VEL:
                f.hold_here(i)
                f.v_sp[i] = 0.0
                self.state.sp_type_mask[i] = 0x0FFF
                self.io.event(self.sysid, "failsafe",
                              f"no velocity setpoint for {timeout:g} s: stop and hold")
        if f.taking_off[i] and abs(f.pos[i, 2] - f.p_sp[i, 2]) < 0.1:
            f.taking_off[i] = False
            self.io.event(self.sysid, "takeoff complete", f"{f.pos[i, 2] - f.home[i, 2]:.2f} m")
            if self.mode.behaviour == "takeoff":
                self.set_mode(self.flavour.by_name(self.flavour.after_takeoff), "takeoff complete")
        if self.rtl_phase:
            self._rtl_step()
        if not self.armed or not f.landed[i]:
            self.ground_since = now
        elif f.ctrl[i] == LAND or self.mode.behaviour in ("land", "rtl"):
            if now - self.ground_since >= self.timing["land_disarm"]:
                self.arm(False, "landed")
        elif self.timing["disarm_delay"] > 0 and now - self.ground_since >= self.timing[
                "disarm_delay"] and not f.taking_off[i]:
            self.arm(False, f"auto-disarm after {self.timing['disarm_delay']:g} s on the ground")

    def _rtl_step(self) -> None:
        f, i = self.fleet, self.i
        err = np.linalg.norm(f.p_sp[i] - f.pos[i])
        if self.rtl_phase == 1 and err < 0.3:
            self.rtl_phase = 2
            f.p_sp[i] = (f.home[i, 0], f.home[i, 1], f.pos[i, 2])
        elif self.rtl_phase == 2 and err < 0.3:
            self.rtl_phase = 3
            f.p_sp[i] = f.pos[i]
            f.ctrl[i] = LAND
        elif self.rtl_phase == 3 and f.landed[i]:
            self.rtl_phase = 0


def stream_index(msgid: int) -> int | None:
    return BY_ID.get(int(msgid))
