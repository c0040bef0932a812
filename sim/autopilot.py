"""The autopilot of one vehicle at the message level: commands, modes, setpoints, missions,
parameters, failsafes.

It owns no physics: it writes what the controller tracks into the shared Fleet arrays (row i)
and answers every command addressed to it with a truthful COMMAND_ACK, as the real flavour does.
Replies (ACKs, parameter and mission transfers) go to the client that asked, in the MAVLink
version it spoke; what every client must learn (STATUSTEXT, a changed parameter, mission
progress, a new home) goes to all of them. A refusal's STATUSTEXT is sent before its ACK, so a
client that reads the ACK already has the reason.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim import params as P
from sim import setpoints
from sim.flavours import Flavour, Mode
from sim.mission import Executor, Item, MissionProtocol
from sim.physics import ACC, IDLE, LAND, POS, VEL, YAW_RATE_MAX

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_DISARM = 21196
CRITICAL, WARNING, NOTICE, INFO = 2, 4, 5, 6

CMD_ARM, CMD_TAKEOFF, CMD_LAND, CMD_RTL, CMD_SET_MODE = 400, 22, 21, 20, 176
CMD_LAND_START, CMD_CHANGE_SPEED, CMD_SET_INTERVAL, CMD_REQUEST = 189, 178, 511, 512
CMD_REQ_CAPS, CMD_GET_HOME, CMD_REPOSITION, CMD_CONDITION_YAW = 520, 410, 192, 115
CMD_SET_HOME, CMD_MISSION_START, CMD_SET_MISSION_CURRENT = 179, 300, 224
REPOSITION_CHANGE_MODE = 1
FRAMES_AMSL, FRAMES_RELATIVE = (0, 5), (3, 6, 10, 11)  # terrain frames: ground is flat at home
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND, FTP_ACK = 129, 7, 128
FTP_TERMINATE, FTP_RESET = 1, 2
BOOT_TEXT_AFTER = 1.0  # s after start: the estimator "converges" and says so


class AutopilotState:
    """Per-vehicle fields the telemetry needs, as arrays (one row per vehicle)."""

    def __init__(self, n: int, autopilot: int, homes: np.ndarray | None = None) -> None:
        self.autopilot = autopilot
        self.custom_mode = np.zeros(n, np.uint32)
        self.base_mode = np.zeros(n, np.uint8)
        self.sp_type_mask = np.full(n, 0x0FFF, np.uint16)
        # HOME_POSITION / RTL target, ENU; DO_SET_HOME moves it (the ground and the LOCAL_NED
        # origin stay where the vehicle booted, as an EKF origin does)
        self.home = np.zeros((n, 3)) if homes is None else np.array(homes, float)
        self.mission_seq = np.zeros(n, np.uint16)
        self.mission_total = np.zeros(n, np.uint16)
        self.mission_state = np.ones(n, np.uint8)
        self.mission_mode = np.full(n, 2, np.uint8)
        self.comm_errors = np.zeros(n, np.int64)   # datagrams dropped on this vehicle's links
        self.comm_drop_rate = np.zeros(n, np.uint16)  # of those in the last second, centi-%


class Vehicle:
    """Vehicle i (0-based row) with MAVLink sysid `sysid`."""

    def __init__(self, i: int, sysid: int, flavour: Flavour, fleet, state: AutopilotState,
                 origin, io, param_overrides: dict[str, float], state_file=None) -> None:
        self.i, self.sysid, self.flavour = i, sysid, flavour
        self.px4 = flavour.name == "px4"
        self.fleet, self.state, self.origin, self.io = fleet, state, origin, io
        self.params = P.ParamStore(flavour.name, sysid, param_overrides, state_file)
        self.timing = P.apply(flavour.name, self.params, fleet, i)
        self.mode: Mode = flavour.by_name(flavour.initial_mode)
        self.last_setpoint = -math.inf   # monotonic time of the last setpoint (applied or stored)
        self.booted = time.monotonic()
        self.ground_since = self.booted
        self.boot_text_at = self.booted + BOOT_TEXT_AFTER + (i % 20) * 0.05
        self.rtl_phase = 0
        self.rtl_wait_until = 0.0
        self.takeoff_p7 = math.nan
        self.land_target = None        # ENU xy a NAV_LAND flies to before descending
        self.auto_takeoff = False      # PX4: the climb a mission starts with when landed
        self.speed_override: float | None = None
        self.alive = True
        self.setpoints_applied = 0
        self.setpoints_ignored = 0
        self.missions = MissionProtocol(self, flavour.name)
        self.executor = Executor(self, self.missions, flavour.name)
        self._apply_speed()
        self._update_mode_fields()
        self._update_mission_fields()

    # -- state --------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.fleet.armed[self.i])

    @property
    def landed(self) -> bool:
        return bool(self.fleet.landed[self.i])

    def _update_mode_fields(self) -> None:
        base = 1 | 16  # CUSTOM_MODE_ENABLED | STABILIZE_ENABLED
        if self.mode.behaviour in ("guided", "takeoff", "hold", "land", "rtl", "auto"):
            base |= 8  # GUIDED_ENABLED
        if self.mode.behaviour == "auto":
            base |= 4  # AUTO_ENABLED
        if self.armed:
            base |= 128
        self.state.base_mode[self.i] = base
        self.state.custom_mode[self.i] = self.mode.custom_mode

    def _update_mission_fields(self) -> None:
        seq, total, state = self.executor.state()
        i = self.i
        self.state.mission_seq[i] = seq
        self.state.mission_total[i] = min(total, 65535)
        self.state.mission_state[i] = state
        self.state.mission_mode[i] = 1 if self.mode.behaviour == "auto" else 2

    def text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every client of this vehicle."""
        self.io.statustext(self.i, severity, text)

    def _apply_speed(self) -> None:
        """The horizontal speed limit of the current mode (a DO_CHANGE_SPEED lasts until the
        next mode change, as the real position controllers re-initialise then)."""
        b = self.mode.behaviour
        speed = self.timing["rtl_speed"] if b == "rtl" else (
            self.timing["cruise"] if b == "auto" else self.timing["speed_limit"])
        if self.speed_override is not None:
            speed = self.speed_override
        self.fleet.vmax_xy[self.i] = speed

    def set_mode(self, mode: Mode, why: str) -> None:
        f, i = self.fleet, self.i
        previous = self.mode
        self.mode = mode
        f.taking_off[i] = mode.behaviour == "takeoff" and f.taking_off[i]
        self.rtl_phase = 0
        self.land_target = None
        self.auto_takeoff = False
        self.speed_override = None
        f.yaw_rate_max[i] = YAW_RATE_MAX
        f.a_ff[i] = 0.0
        if previous.behaviour == "auto" and mode is not previous:
            self.executor.stop()
        if mode.behaviour == "land":
            f.p_sp[i] = f.pos[i]
            f.ctrl[i] = LAND if not f.landed[i] else IDLE
        elif mode.behaviour == "rtl":
            self.start_rtl()
        elif mode.behaviour == "auto":
            f.hold_here(i)
            self.executor.start(restart=self.timing["mission_restart"] >= 1)
        elif mode.behaviour != "takeoff":
            f.hold_here(i)
        f.yaw_sp[i] = np.nan
        f.yaw_rate_sp[i] = np.nan
        self.state.sp_type_mask[i] = 0x0FFF
        self._apply_speed()
        self._update_mode_fields()
        self._update_mission_fields()
        if previous is not mode:
            self.io.event(self.sysid, "mode", f"{previous.name} -> {mode.name} ({why})")
            self.text(INFO, f"Mode {mode.name}" if not self.px4 else f"Mode: {mode.name}")
        self.io.heartbeat_now(i)

    def arm(self, on: bool, why: str) -> None:
        f, i = self.fleet, self.i
        if bool(f.armed[i]) == on:
            return
        f.armed[i] = on
        if not on:
            f.ctrl[i] = IDLE
            f.taking_off[i] = False
            f.a_ff[i] = 0.0
        else:
            f.hold_here(i)
        self.ground_since = time.monotonic()
        self._update_mode_fields()
        self.io.event(self.sysid, "armed" if on else "disarmed", why)
        if self.px4:
            self.text(INFO, f"{'Armed' if on else 'Disarmed'} by {why}")
        else:
            self.text(INFO, f"{'Arming' if on else 'Disarming'} motors ({why})")
        self.io.heartbeat_now(i)

    # -- the receive path ---------------------------------------------------------------
    def refuse(self, msg, src) -> str | None:
        """The one place that decides whether a frame reaching this vehicle's socket is for it:
        None to accept, else the reason it is dropped. A message for another sysid is not this
        vehicle's, even on the shared GCS port (each vehicle acts on its own copy); broadcast
        (target_system 0) is for the receiving vehicle."""
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            return "foreign"
        return None

    def handle(self, msg, src) -> None:
        """Act on an accepted message; src is where it came from (Source: endpoint, address,
        MAVLink version), the address replies go to."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command_message(msg, src)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.on_setpoint(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self.on_setpoint(msg, global_int=True)
        elif kind == "SET_MODE":
            mode = self._mode_from(msg.custom_mode, None)
            result, text = self.request_mode(mode) if mode else (DENIED, "unknown mode")
            self._ack(src, msg, 11, result, text)
        elif kind == "PARAM_REQUEST_LIST":
            if not self.px4:  # ArduPilot sends its banner to a client that fetches params
                self.io.reply(src, self._statustext(INFO, "ArduCopter V4.5.0 (sim)"))
                self.io.reply(src, self._statustext(INFO, "Frame: QUAD/X"))
            for k, name in enumerate(self.params.names):
                self.io.reply(src, self._param_value(name, k))
        elif kind == "PARAM_REQUEST_READ":
            names = self.params.names
            name = msg.param_id if msg.param_index < 0 else (
                names[msg.param_index] if msg.param_index < len(names) else None)
            if name in self.params:
                self.io.reply(src, self._param_value(name, self.params.index[name]))
        elif kind == "PARAM_SET":
            self._param_set(msg, src)
        elif kind == "MISSION_SET_CURRENT":
            if not self._set_current(int(msg.seq)):
                self.text(WARNING, f"Mission: no item {msg.seq}")
            self.io.mission_current_now(self.i)
        elif self.missions.handle(msg, src, time.monotonic()):
            pass
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp(msg, src)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.io.reply(src, mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))

    def _ack(self, src, msg, command: int, result: int, text: str) -> None:
        if text:
            self.text(WARNING if result != ACCEPTED else INFO, text)
        self.io.reply(src, mav.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command_message(self, msg, src) -> None:
        comp = getattr(msg, "target_component", 0)
        if comp not in (0, 1):
            return
        if msg.get_type() == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4,
                 msg.param5, msg.param6, msg.param7)
            frame = None
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4,
                 float(msg.x), float(msg.y), msg.z)
            frame = int(msg.frame)
        result, text = self.command(int(msg.command), p, src, frame)
        self._ack(src, msg, msg.command, result, text)

    @staticmethod
    def _statustext(severity: int, text: str):
        return mav.MAVLink_statustext_message(severity, text.encode()[:50])

    # -- parameters ---------------------------------------------------------------------
    def _param_value(self, name: str, index: int):
        spec = self.params.specs[name]
        return mav.MAVLink_param_value_message(
            name.encode(), P.wire_value(self.flavour.name, spec, self.params[name]), spec.type,
            len(self.params), index)

    def _param_set(self, msg, src) -> None:
        name = msg.param_id
        spec = self.params.specs.get(name)
        if spec is None:
            self.text(WARNING, f"Unknown parameter {name}")
            return
        value = P.check_set(self.flavour.name, spec, msg.param_value, int(msg.param_type))
        index = self.params.index[name]
        if isinstance(value, str):
            self.text(WARNING, value)
            self.io.reply(src, self._param_value(name, index))
            return
        self.params.set(name, value)
        self.timing = P.apply(self.flavour.name, self.params, self.fleet, self.i)
        self._apply_speed()
        self.io.event(self.sysid, "param", f"{name} = {value:g}")
        if not spec.drives:
            self.text(INFO, f"{name} stored; the emulator does not model it")
        self.io.broadcast(self.i, self._param_value(name, index))

    # -- file transfer ------------------------------------------------------------------
    def _ftp(self, msg, src) -> None:
        """No MAVFTP server: every request gets an immediate NAK (ERR_UnknownCommand), so a
        client (MAVProxy's parameter download) falls back to the PARAM protocol at once."""
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq = int.from_bytes(payload[0:2], "little")
        session, opcode = payload[2], payload[3]
        ok = opcode in (FTP_TERMINATE, FTP_RESET)
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = session
        reply[3] = FTP_ACK if ok else FTP_NAK
        reply[4] = 0 if ok else 1      # size
        reply[5] = opcode              # req_opcode
        if not ok:
            reply[12] = FTP_ERR_UNKNOWN_COMMAND
        self.io.reply(src, mav.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))

    def _mode_from(self, p2: float, p3: float | None) -> Mode | None:
        if not math.isfinite(p2):
            return None
        if self.px4 and p3 is not None:
            sub = int(p3) if math.isfinite(p3) else 0
            return self.flavour.by_custom((int(p2) << 16) | (sub << 24))
        return self.flavour.by_custom(int(p2))

    # -- commands -----------------------------------------------------------------------
    def refusal(self) -> int:
        """The code each flavour answers a state-dependent refusal with."""
        return FAILED if not self.px4 else TEMP_REJECTED

    def command(self, cmd: int, p: tuple, src, frame: int | None = None) -> tuple[int, str]:
        i = self.i
        if cmd == CMD_ARM:
            if p[0] == 1:
                if self.armed:
                    return ACCEPTED, ""
                if not self.mode.armable:
                    return self.refusal(), f"Arm: mode {self.mode.name} not armable"
                self.arm(True, "external command" if self.px4 else "ARM_DISARM")
                return ACCEPTED, ""
            if p[0] == 0:
                if not self.armed:
                    return ACCEPTED, ""
                if not self.landed and p[1] != FORCE_DISARM:
                    return self.refusal(), "Disarm: vehicle is flying (use force 21196)"
                self.arm(False, ("external command" if self.px4 else "ARM_DISARM")
                         + (" forced" if not self.landed else ""))
                return ACCEPTED, ""
            return DENIED, "ARM_DISARM: param1 must be 0 or 1"
        if cmd == CMD_SET_MODE:
            mode = self._mode_from(p[1], p[2])
            if mode is None:
                return DENIED, f"Mode change failed: unknown mode {p[1]:g}/{p[2]:g}"
            return self.request_mode(mode)
        if cmd == CMD_TAKEOFF:
            return self.takeoff(p[6])
        if cmd == CMD_LAND:
            return self.request_mode(self._mode_of("land"))
        if cmd == CMD_LAND_START:
            return self._land_start()
        if cmd == CMD_RTL:
            return self.request_mode(self._mode_of("rtl"))
        if cmd == CMD_CHANGE_SPEED:
            if not math.isfinite(p[1]) or p[1] <= 0:
                return DENIED, "DO_CHANGE_SPEED: speed must be > 0"
            self.change_speed(p[0], p[1])
            return ACCEPTED, ""
        if cmd == CMD_REPOSITION:
            return self._reposition(p, frame)
        if cmd == CMD_CONDITION_YAW:
            if self.px4:
                return UNSUPPORTED, ""
            if not (0.0 <= p[0] <= 360.0) or p[3] not in (0.0, 1.0):
                return FAILED, "CONDITION_YAW: angle 0..360 and relative 0/1 expected"
            self.condition_yaw(*p[:4])
            return ACCEPTED, ""
        if cmd == CMD_SET_HOME:
            return self._set_home_command(p, frame)
        if cmd == CMD_MISSION_START:
            return self._mission_start(p)
        if cmd == CMD_SET_MISSION_CURRENT:
            seq = int(p[0]) if math.isfinite(p[0]) else -1
            if not self._set_current(seq):
                return DENIED, f"Mission: no item {p[0]:g}"
            if p[1] == 1:
                self.executor.jumps = {}
            self.io.mission_current_now(i)
            return ACCEPTED, ""
        if cmd == CMD_SET_INTERVAL:
            return self.io.set_interval(i, src, p[0], p[1])
        if cmd == CMD_REQUEST:
            return self.io.request_message(i, src, p[0])
        if cmd == CMD_REQ_CAPS:
            return self.io.request_message(i, src, 148)
        if cmd == CMD_GET_HOME:
            return self.io.request_message(i, src, 242)
        return UNSUPPORTED, ""

    def _mode_of(self, behaviour: str) -> Mode:
        return next(m for m in self.flavour.modes if m.behaviour == behaviour)

    def request_mode(self, mode: Mode) -> tuple[int, str]:
        if mode is self.mode:
            return ACCEPTED, ""  # as the real ones: re-selecting the mode changes nothing
        if mode.behaviour == "guided" and self.px4:
            if time.monotonic() - self.last_setpoint > self.timing["setpoint_timeout"]:
                return TEMP_REJECTED, "OFFBOARD rejected: no setpoints streaming"
        if mode.behaviour == "takeoff" and not self.armed:
            return TEMP_REJECTED, "Takeoff rejected: disarmed"
        if mode.behaviour == "takeoff":
            return self.takeoff(float("nan"))
        if mode.behaviour == "auto":
            if not self.executor.has_mission():
                return self.refusal(), (f"Mode change failed: {mode.name} needs a mission"
                                        if not self.px4 else "Mission rejected: no mission")
            if not self.px4 and self.armed and self.landed:
                first = self.executor.first_nav()
                if first is None or first.command != CMD_TAKEOFF:
                    self.text(CRITICAL, "Auto: Missing Takeoff Cmd")
                    return FAILED, ""
        self.set_mode(mode, "commanded")
        return ACCEPTED, ""

    def takeoff(self, p7: float) -> tuple[int, str]:
        f, i = self.fleet, self.i
        if f.taking_off[i] and self.armed and (not math.isfinite(p7) or p7 == self.takeoff_p7):
            return ACCEPTED, ""  # a retransmission (lost or late ACK) of the climb under way
        if not self.px4:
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
            if not self.landed:
                return TEMP_REJECTED, "Takeoff rejected: already flying"
            home_amsl = float(self.origin.alt + self.state.home[i, 2])
            alt = self._px4_takeoff_height(p7 - home_amsl if math.isfinite(p7) else None)
            self.mode = self.flavour.by_name("AUTO.TAKEOFF")
            self._apply_speed()
            self._update_mode_fields()
            self._update_mission_fields()
            self.io.event(self.sysid, "mode", "-> AUTO.TAKEOFF (takeoff)")
        f.p_sp[i] = (f.pos[i, 0], f.pos[i, 1], self.state.home[i, 2] + alt)
        f.v_ff[i] = 0.0
        f.a_ff[i] = 0.0
        f.ctrl[i] = POS
        f.taking_off[i] = True
        self.takeoff_p7 = p7
        self.io.event(self.sysid, "takeoff", f"to {alt:.2f} m above home")
        self.io.heartbeat_now(i)
        return ACCEPTED, ""

    def _px4_takeoff_height(self, requested: float | None) -> float:
        """PX4 climbs at least to MIS_TAKEOFF_ALT above home: a lower request is raised to it
        with a warning (navigator takeoff: "Using minimum takeoff altitude")."""
        minimum = self.timing["takeoff_alt"]
        if requested is None:
            self.text(INFO, f"Using minimum takeoff altitude: {minimum:.2f} m")
            return minimum
        if requested < minimum:
            if requested < minimum - 0.1:
                self.text(CRITICAL, f"Using minimum takeoff altitude: {minimum:.2f} m")
            return minimum
        return requested

    def _land_start(self) -> tuple[int, str]:
        """DO_LAND_START: continue the mission at its landing sequence (a DO_LAND_START item),
        in AUTO; without one both stacks refuse."""
        items = self.missions.items
        start = next((k for k, it in enumerate(items)
                      if it.command == CMD_LAND_START and k >= self.executor.first), None)
        if start is None:
            return FAILED, "No landing sequence in the mission; use LAND mode"
        auto = self._mode_of("auto")
        if self.landed:
            return FAILED, "Landing sequence: vehicle is on the ground"
        self.executor.set_current(start)
        if self.mode is not auto:
            self.set_mode(auto, "DO_LAND_START")
            self.executor.set_current(start)
        self._update_mission_fields()
        return ACCEPTED, ""

    def _mission_start(self, p: tuple) -> tuple[int, str]:
        auto = self._mode_of("auto")
        if not self.px4 and (p[0] != 0 or p[1] != 0):
            return DENIED, "MISSION_START: first/last item not supported"
        if self.px4 and math.isfinite(p[0]) and p[0] > 0:
            if not self._set_current(int(p[0])):
                return DENIED, f"Mission: no item {p[0]:g}"
        if self.mode is auto:
            self.executor.start(restart=False)
            return ACCEPTED, ""
        return self.request_mode(auto)

    def _set_current(self, seq: int) -> bool:
        ok = self.executor.set_current(seq)
        if ok and self.mode.behaviour == "auto":
            self.executor.running = True
        self._update_mission_fields()
        return ok

    def _location(self, p: tuple, frame: int | None):
        """(east, north, up) of a command's location (lat/lon NaN or 0,0: here; alt NaN: now),
        or a refusal string. COMMAND_INT x/y are 1e-7 deg; COMMAND_LONG p5/p6 degrees, AMSL."""
        f, i = self.fleet, self.i
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            if frame not in FRAMES_AMSL + FRAMES_RELATIVE:
                return f"frame {frame} is not a global frame"
            lat, lon = lat * 1e-7, lon * 1e-7
        here = (not math.isfinite(lat) or not math.isfinite(lon)) or (lat == 0 and lon == 0)
        if not here and not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return f"latitude/longitude {lat:g}, {lon:g} out of range"
        if here:
            e, n = float(f.pos[i, 0]), float(f.pos[i, 1])
        else:
            e, n, _ = (float(v) for v in self.origin.to_local(lat, lon, 0.0))
        if not math.isfinite(alt):
            u = float(f.pos[i, 2])
        elif frame in FRAMES_RELATIVE:
            u = float(self.state.home[i, 2] + alt)
        else:
            u = float(alt - self.origin.alt)
        return e, n, u

    def _reposition(self, p: tuple, frame: int | None) -> tuple[int, str]:
        """DO_REPOSITION: fly to a location and hold there. ArduPilot (COMMAND_INT only) needs
        GUIDED or the CHANGE_MODE flag (then switches to GUIDED); PX4 flies it in AUTO.LOITER,
        switching to it with the flag, yaw in param4 (rad), speed in param1."""
        if not self.px4 and frame is None:
            return UNSUPPORTED, ""  # Copter handles DO_REPOSITION as COMMAND_INT only
        change = math.isfinite(p[1]) and int(p[1]) & REPOSITION_CHANGE_MODE
        target_mode = self._mode_of("guided") if not self.px4 else \
            self.flavour.by_name(self.flavour.hold_mode)
        if self.mode is not target_mode and not change:
            return DENIED, f"Reposition: not in {target_mode.name} (set the change-mode flag)"
        where = self._location(p, frame)
        if isinstance(where, str):
            return DENIED, f"Reposition: {where}"
        if not self.armed or self.landed:
            return self.refusal(), "Reposition: take off first"
        if self.mode is not target_mode:
            self.set_mode(target_mode, "DO_REPOSITION")
        f, i = self.fleet, self.i
        f.p_sp[i] = where
        f.v_ff[i] = 0.0
        f.a_ff[i] = 0.0
        f.ctrl[i] = POS
        f.taking_off[i] = False
        if self.px4 and math.isfinite(p[0]) and p[0] > 0:
            self.change_speed(1, p[0])
        if self.px4 and math.isfinite(p[3]):
            f.yaw_sp[i] = p[3] % (2 * math.pi)
        self.io.event(self.sysid, "reposition", f"to {where[0]:.1f}, {where[1]:.1f}, "
                                                f"{where[2]:.1f}")
        return ACCEPTED, ""

    def _set_home_command(self, p: tuple, frame: int | None) -> tuple[int, str]:
        f, i = self.fleet, self.i
        if p[0] == 1 or (p[4] == 0 and p[5] == 0):
            where = (float(f.pos[i, 0]), float(f.pos[i, 1]), float(f.pos[i, 2]))
        else:
            where = self._location(p, frame)
            if isinstance(where, str):
                return DENIED, f"DO_SET_HOME: {where}"
            if math.hypot(where[0] - f.home[i, 0], where[1] - f.home[i, 1]) > 50_000:
                return FAILED, "DO_SET_HOME: more than 50 km from the EKF origin"
        self.set_home(where)
        return ACCEPTED, ""

    def set_home(self, where) -> None:
        self.state.home[self.i] = where
        self.io.event(self.sysid, "home", f"{where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}")
        self.io.home_changed(self.i)

    # -- mission control primitives (sim.mission.Executor drives these) -----------------
    def item_position(self, item: Item) -> tuple[float, float, float]:
        f, i = self.fleet, self.i
        if item.x == 0 and item.y == 0:
            e, n = float(f.pos[i, 0]), float(f.pos[i, 1])
        else:
            e, n, _ = (float(v) for v in self.origin.to_local(item.x * 1e-7, item.y * 1e-7, 0.0))
        if item.frame in FRAMES_AMSL:
            u = float(item.z - self.origin.alt)
        else:
            u = float(self.state.home[i, 2] + item.z)
        return e, n, u

    def fly_to(self, target) -> None:
        f, i = self.fleet, self.i
        f.p_sp[i] = target
        f.v_ff[i] = 0.0
        f.a_ff[i] = 0.0
        f.ctrl[i] = POS if not f.landed[i] else IDLE

    def takeoff_to(self, up: float) -> bool:
        f, i = self.fleet, self.i
        height = up - self.state.home[i, 2]
        if self.px4:
            height = self._px4_takeoff_height(height)
        target = self.state.home[i, 2] + height
        if not f.landed[i] and f.pos[i, 2] >= target - 0.1:
            return False  # already above it: the take-off item is complete
        f.p_sp[i] = (f.pos[i, 0], f.pos[i, 1], target)
        f.v_ff[i] = 0.0
        f.ctrl[i] = POS
        f.taking_off[i] = True
        return True

    def takeoff_done(self) -> bool:
        return not self.fleet.taking_off[self.i] and not self.landed

    def land_at(self, target) -> None:
        f, i = self.fleet, self.i
        if target is not None and math.hypot(target[0] - f.pos[i, 0],
                                             target[1] - f.pos[i, 1]) > 0.5:
            self.land_target = (target[0], target[1])
            f.p_sp[i] = (target[0], target[1], f.pos[i, 2])
            f.ctrl[i] = POS
            return
        self.land_target = None
        f.p_sp[i] = f.pos[i]
        f.ctrl[i] = LAND if not f.landed[i] else IDLE

    def landed_and_stopped(self) -> bool:
        return self.landed and self.land_target is None

    def reached(self, target, radius_param: float) -> bool:
        f, i = self.fleet, self.i
        d = np.asarray(target) - f.pos[i]
        if self.px4:
            r = radius_param if math.isfinite(radius_param) and radius_param > 0 \
                else self.timing["wp_radius"]
            return math.hypot(d[0], d[1]) <= r and abs(d[2]) <= self.timing["wp_radius_z"]
        return float(np.linalg.norm(d)) <= self.timing["wp_radius"]

    def change_speed(self, kind: float, speed: float) -> None:
        f, i = self.fleet, self.i
        if not math.isfinite(speed):
            return
        kind = int(kind) if math.isfinite(kind) else 1
        if speed == -2 and kind in (0, 1):
            self.speed_override = None
            self._apply_speed()
        if speed <= 0:
            return
        if kind in (0, 1):
            self.speed_override = min(speed, 20.0)
            f.vmax_xy[i] = self.speed_override
        elif kind == 2:
            f.vmax_up[i] = min(speed, 10.0)
        elif kind == 3:
            f.vmax_dn[i] = min(speed, 5.0)

    def condition_yaw(self, angle: float, rate: float, direction: float, relative: float) -> None:
        f, i = self.fleet, self.i
        if not math.isfinite(angle):
            return
        if relative == 1:
            sign = -1.0 if direction == -1 else 1.0
            target = f.yaw[i] + sign * math.radians(angle)
        else:
            target = math.radians(angle)
        f.yaw_sp[i] = target % (2 * math.pi)
        f.yaw_rate_sp[i] = np.nan
        f.yaw_rate_max[i] = math.radians(rate) if math.isfinite(rate) and rate > 0 \
            else YAW_RATE_MAX

    def set_home_from_item(self, item: Item) -> None:
        if item.param1 == 1 or (item.x == 0 and item.y == 0):
            f, i = self.fleet, self.i
            self.set_home((float(f.pos[i, 0]), float(f.pos[i, 1]), float(f.pos[i, 2])))
        else:
            self.set_home(self.item_position(replace_frame(item)))

    def item_reached(self, seq: int) -> None:
        self.io.broadcast(self.i, mav.MAVLink_mission_item_reached_message(seq))
        if not self.px4:
            self.text(INFO, f"Reached command #{seq}")

    def current_changed(self) -> None:
        self._update_mission_fields()
        self.io.mission_current_now(self.i)

    def mission_complete(self) -> None:
        f, i = self.fleet, self.i
        self._update_mission_fields()
        self.io.mission_current_now(i)
        self.text(INFO, "Mission complete" if not self.px4 else "Mission finished, loitering")
        if not f.landed[i] and f.ctrl[i] != LAND and not self.rtl_phase:
            f.hold_here(i)

    # -- RTL ----------------------------------------------------------------------------
    def start_rtl(self) -> None:
        """Climb to RTL_ALT (at least RTL_CLIMB_MIN higher), fly home at RTL_SPEED, wait
        RTL_LOIT_TIME, then land (ArduPilot: descend to RTL_ALT_FINAL instead when it is set).
        Landing follows the descent profile (physics.Fleet.descent_rate)."""
        f, i = self.fleet, self.i
        self.land_target = None
        if f.landed[i]:
            self.rtl_phase = 0
            f.hold_here(i)
            return
        home = self.state.home[i]
        climb_to = max(f.pos[i, 2], home[2] + self.timing["rtl_alt"],
                       f.pos[i, 2] + self.timing["rtl_climb_min"])
        self.rtl_phase = 1
        f.p_sp[i] = (f.pos[i, 0], f.pos[i, 1], climb_to)
        f.v_ff[i] = 0.0
        f.a_ff[i] = 0.0
        f.ctrl[i] = POS
        f.vmax_xy[i] = self.timing["rtl_speed"]

    def rtl_done(self) -> bool:
        return self.rtl_phase == 0 or self.rtl_phase == 5

    def _rtl_step(self, now: float) -> None:
        f, i = self.fleet, self.i
        err = np.linalg.norm(f.p_sp[i] - f.pos[i])
        home = self.state.home[i]
        if self.rtl_phase == 1 and err < 0.3:
            self.rtl_phase = 2
            f.p_sp[i] = (home[0], home[1], f.pos[i, 2])
        elif self.rtl_phase == 2 and err < 0.3:
            self.rtl_phase = 3
            self.rtl_wait_until = now + self.timing["rtl_loiter"]
        elif self.rtl_phase == 3 and now >= self.rtl_wait_until:
            final = self.timing["rtl_alt_final"]
            if final > 0 and f.pos[i, 2] - home[2] > final:
                self.rtl_phase = 4
                f.p_sp[i] = (home[0], home[1], home[2] + final)
            else:
                self.rtl_phase = 6
                f.p_sp[i] = f.pos[i]
                f.ctrl[i] = LAND
        elif self.rtl_phase == 4 and err < 0.3:
            self.rtl_phase = 5  # hovering at RTL_ALT_FINAL: done
        elif self.rtl_phase == 6 and f.landed[i]:
            self.rtl_phase = 0

    # -- setpoints ----------------------------------------------------------------------
    def on_setpoint(self, msg, global_int: bool = False) -> None:
        f, i = self.fleet, self.i
        if global_int:
            target = setpoints.decode_global(msg, self.origin.to_local, self.state.home[i],
                                             self.px4)
        else:
            frames = (1, 7, 8, 9) if not self.px4 else (1, 8)
            target = setpoints.decode(msg, frames, f.pos[i], f.home[i], float(f.yaw[i]),
                                      self.px4)
        if isinstance(target, str):
            self.setpoints_ignored += 1
            self.io.setpoint(self.sysid, msg, False, target)
            return
        if self.px4:
            self.last_setpoint = time.monotonic()  # a stream counts even before OFFBOARD
        reason = ""
        if self.mode.behaviour != "guided":
            reason = f"mode {self.mode.name} is not {self.flavour.guided_mode}"
        elif not self.armed:
            reason = "disarmed"
        elif self.landed and not self.px4:
            reason = "landed: take off first (NAV_TAKEOFF)"
        if reason:
            self.setpoints_ignored += 1
            self.io.setpoint(self.sysid, msg, False, reason)
            return
        self.last_setpoint = time.monotonic()
        acc = target.acceleration if target.acceleration is not None else (0.0, 0.0, 0.0)
        if target.position is None and target.velocity is None:
            f.a_ff[i] = acc
            f.ctrl[i] = ACC
        elif target.position is None:
            f.v_sp[i] = target.velocity
            f.a_ff[i] = acc
            f.ctrl[i] = VEL
        else:
            f.p_sp[i] = target.position
            f.v_ff[i] = target.velocity if target.velocity is not None else (0.0, 0.0, 0.0)
            f.v_sp[i] = f.v_ff[i]
            f.a_ff[i] = acc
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
        if self.boot_text_at and now >= self.boot_text_at:
            self.boot_text_at = 0.0
            self._boot_texts()
        self.missions.tick(now)
        timeout = self.timing["setpoint_timeout"]
        if self.mode.behaviour == "guided" and now - self.last_setpoint > timeout:
            if self.px4 and self.armed:
                self.text(CRITICAL, "Failsafe: offboard control lost, holding")
                self.set_mode(self.flavour.by_name(self.flavour.hold_mode),
                              f"offboard setpoints lost for {timeout:g} s")
            elif f.ctrl[i] in (VEL, ACC):
                f.hold_here(i)
                f.v_sp[i] = 0.0
                self.state.sp_type_mask[i] = 0x0FFF
                self.io.event(self.sysid, "failsafe",
                              f"no velocity setpoint for {timeout:g} s: stop and hold")
                self.text(NOTICE, f"Guided: no setpoint for {timeout:g} s, stopping")
        if f.taking_off[i] and abs(f.pos[i, 2] - f.p_sp[i, 2]) < 0.1:
            f.taking_off[i] = False
            self.io.event(self.sysid, "takeoff complete", f"{f.pos[i, 2] - f.home[i, 2]:.2f} m")
            if self.mode.behaviour == "takeoff":
                self.set_mode(self.flavour.by_name(self.flavour.after_takeoff), "takeoff complete")
        if self.land_target is not None and math.hypot(
                self.land_target[0] - f.pos[i, 0], self.land_target[1] - f.pos[i, 1]) < 0.5:
            f.p_sp[i] = (self.land_target[0], self.land_target[1], f.pos[i, 2])
            self.land_target = None
            f.ctrl[i] = LAND
        if self.rtl_phase:
            self._rtl_step(now)
        if self.mode.behaviour == "auto":
            self._auto_step(now)
        if not self.armed or not f.landed[i]:
            self.ground_since = now
        elif f.ctrl[i] == LAND or self.mode.behaviour in ("land", "rtl"):
            if now - self.ground_since >= self.timing["land_disarm"]:
                self.arm(False, "landing" if self.px4 else "landed")
        elif self.timing["disarm_delay"] > 0 and now - self.ground_since >= self.timing[
                "disarm_delay"] and not f.taking_off[i]:
            self.arm(False, "auto preflight disarming" if self.px4 else
                     f"auto-disarm after {self.timing['disarm_delay']:g} s on the ground")

    def _auto_step(self, now: float) -> None:
        ex = self.executor
        if not self.armed or not ex.running:
            return
        f, i = self.fleet, self.i
        if self.px4 and f.landed[i] and not self.auto_takeoff and not ex.started \
                and not ex.complete:
            item = ex.items[ex.current] if ex.current < len(ex.items) else None
            if item is None or item.command != CMD_TAKEOFF:
                # PX4 starts a mission without a take-off item by climbing to MIS_TAKEOFF_ALT
                self.auto_takeoff = self.takeoff_to(self.state.home[i, 2])
                return
        if self.auto_takeoff:
            if not self.takeoff_done():
                return
            self.auto_takeoff = False
            ex.started = False
        before = (ex.current, ex.complete)
        ex.tick(now)
        if (ex.current, ex.complete) != before:
            self._update_mission_fields()

    def _boot_texts(self) -> None:
        if self.px4:
            self.text(INFO, "[ekf2] GPS checks passed")
            self.text(INFO, "Ready for takeoff!")
        else:
            self.text(INFO, "EKF3 IMU0 origin set")
            self.text(INFO, "EKF3 IMU0 is using GPS")

    # -- what the mission protocol asks of its host ---------------------------------------
    def reply(self, src, msg) -> None:
        self.io.reply(src, msg)

    def broadcast(self, msg) -> None:
        self.io.broadcast(self.i, msg)

    def home_item(self) -> Item:
        lat, lon, alt = self.origin.to_global(*self.state.home[self.i])
        return Item(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, int(round(float(lat) * 1e7)),
                    int(round(float(lon) * 1e7)), float(alt))

    def changed(self) -> None:
        if "MIS_TOTAL" in self.params:
            self.params.set_internal("MIS_TOTAL", len(self.missions.items))
        self.executor.mission_changed()
        if self.mode.behaviour == "auto" and not self.executor.running:
            self.fleet.hold_here(self.i)
        self._update_mission_fields()
        self.io.mission_current_now(self.i)

    def current_seq(self) -> int:
        return int(self.executor.current) if self.executor.running else -1


def replace_frame(item: Item) -> Item:
    """DO_SET_HOME items carry an absolute altitude whatever their frame says (ArduPilot)."""
    return Item(item.seq, 0, item.command, item.current, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, item.x, item.y, item.z)
