"""A tiny fake MAVLink vehicle on a thread, for link unit tests only (real bytes over UDP).

It binds its own port and sends to the client's port (like PX4 SITL / the emulator), answers
COMMAND_LONG with COMMAND_ACK, switches mode, arms, "takes off" by climbing, integrates velocity
setpoints and streams HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, EXTENDED_SYS_STATE
(each at ``rate`` until a SET_MESSAGE_INTERVAL changes it: -1 off, 0 back to ``rate``).
"""

from __future__ import annotations

import math
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.frames import enu_to_global

ORIGIN = (47.397742, 8.545594, 488.0)


class FakeVehicle:
    def __init__(self, client_port: int, sysid: int = 1, flavour: str = "ardupilot",
                 home=(0.0, 0.0, 0.0), refuse: frozenset[int] = frozenset(),
                 silent: bool = False, rate: float = 50.0,
                 mute: frozenset[int] = frozenset(), key: bytes | None = None,
                 lose_acks: frozenset[int] = frozenset()) -> None:
        self.sysid = sysid
        self.flavour = flavour
        self.refuse = refuse
        self.mute = mute  # commands never ACKed
        self.lose_acks = lose_acks  # commands carried out, but their ACK is lost
        self.silent = silent
        self.rate = rate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.client = ("127.0.0.1", client_port)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.rejected = 0  # frames refused (with a key: unsigned or wrongly signed)
        self.signed_received = 0
        if key is not None:  # a signing vehicle: signs everything, accepts only signed frames
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.p = list(home)  # ENU
        self.v = [0.0, 0.0, 0.0]
        self.armed = False
        self.custom_mode = 0
        self.landed = True
        self.target_alt: float | None = None
        self.landing = False
        self.setpoints: list = []  # every SET_POSITION_TARGET_LOCAL_NED received
        self.commands: list[int] = []
        self.intervals: dict[int, float] = {}  # msgid -> s (inf: off), set by the client
        self._due: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.client)

    def _run(self) -> None:
        last = time.monotonic()
        next_tel = last
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
                for msg in self.mav.parse_buffer(data) or ():
                    if msg.get_type() == "BAD_DATA":
                        self.rejected += 1
                        continue
                    self.signed_received += bool(getattr(msg, "_signed", False))
                    self._handle(msg)
            except (TimeoutError, BlockingIOError):
                pass
            except OSError:
                pass
            now = time.monotonic()
            dt, last = now - last, now
            self._step(dt)
            if now >= next_tel and not self.silent:
                next_tel = now + 1.0 / self.rate
                self._telemetry(now)

    def _ack(self, command: int, result: int) -> None:
        if command not in self.lose_acks:
            self.send(self.mav.command_ack_encode(command, result))

    def _handle(self, msg) -> None:
        t = msg.get_type()
        if t == "COMMAND_LONG":
            if msg.target_system not in (0, self.sysid):
                return
            self.commands.append(msg.command)
            if msg.command in self.mute:
                return None
            if msg.command in self.refuse:
                return self._ack(msg.command, mav.MAV_RESULT_DENIED)
            if msg.command == mav.MAV_CMD_DO_SET_MODE:
                if self.flavour == "px4":
                    self.custom_mode = int(msg.param2) << 16 | int(msg.param3) << 24
                else:
                    self.custom_mode = int(msg.param2)
            elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1
            elif msg.command == mav.MAV_CMD_NAV_TAKEOFF:
                if not self.armed:
                    return self._ack(msg.command, mav.MAV_RESULT_DENIED)
                self.target_alt = self.p[2] + msg.param7
                self.landed = False
            elif msg.command == mav.MAV_CMD_NAV_LAND:
                self.landing = True
            elif msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                us = msg.param2
                self.intervals[int(msg.param1)] = (
                    math.inf if us < 0 else 1.0 / self.rate if us == 0 else us * 1e-6)
            self._ack(msg.command, mav.MAV_RESULT_ACCEPTED)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system != self.sysid:
                return
            self.setpoints.append(msg)
            if self.armed and not self.landing:
                self.target_alt = None
                self.v = [msg.vy, msg.vx, -msg.vz]  # NED -> ENU
                if self.v[2] > 0:
                    self.landed = False

    def _step(self, dt: float) -> None:
        if self.landing:
            self.v = [0.0, 0.0, -3.0]
        elif self.target_alt is not None:
            self.v = [0.0, 0.0, max(-3.0, min(3.0, 3.0 * (self.target_alt - self.p[2])))]
        for a in range(3):
            self.p[a] += self.v[a] * dt
        if self.p[2] <= 0.0 and (self.landing or self.v[2] < 0):
            self.p[2] = 0.0
            self.v = [0.0, 0.0, 0.0]
            if self.landing:
                self.landing = False
                self.armed = False
                self.landed = True

    def _stream_due(self, msgid: int, now: float) -> bool:
        interval = self.intervals.get(msgid)
        if interval is None:
            return True
        if now < self._due.get(msgid, 0.0) - 0.002 or math.isinf(interval):
            return False
        self._due[msgid] = max(self._due.get(msgid, 0.0) + interval, now)
        return True

    def _telemetry(self, now: float) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED
                                                        if self.armed else 0)
        ap = mav.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.send(self.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode, 4))
        if self._stream_due(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, now):
            lat, lon, alt = enu_to_global(*self.p, *ORIGIN)
            self.send(self.mav.global_position_int_encode(
                0, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                round(self.p[2] * 1000), round(self.v[1] * 100), round(self.v[0] * 100),
                round(-self.v[2] * 100), 0))
        if self._stream_due(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, now):
            self.send(self.mav.local_position_ned_encode(
                0, self.p[1], self.p[0], -self.p[2], self.v[1], self.v[0], -self.v[2]))
        if self._stream_due(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, now):
            state = (mav.MAV_LANDED_STATE_ON_GROUND if self.landed
                     else mav.MAV_LANDED_STATE_IN_AIR)
            self.send(self.mav.extended_sys_state_encode(0, state))


def speed(v) -> float:
    return math.sqrt(sum(x * x for x in v))
