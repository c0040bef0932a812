"""The MAVLink client of one vehicle: typed methods, bounded waits, non-blocking telemetry.

The only swarmctl module that imports pymavlink. It imports the ardupilotmega MAVLink 2 dialect
directly (no mavutil: that would set MAVLINK_DIALECT for child processes and may stay on MAVLink 1).

Who is heard: only the vehicle's endpoint (the transport locks to it, see link/transport.py) and
only frames from the vehicle's system id; with ``signing_key`` (link/signing.py) only correctly
signed MAVLink 2 frames with a timestamp newer than the last of their stream, and everything
sent is signed. Dropped frames are counted: ``transport.spoofed``, ``unsigned``, ``badsig``,
``foreign``, ``bad`` (:meth:`Vehicle.link_counters`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.config import VehicleConfig
from swarmctl.link.errors import LinkError
from swarmctl.link.fastpath import POSITION_ID, decode_position, encode_setpoint
from swarmctl.link.frames import Origin, global_to_enu, ned_to_enu
from swarmctl.link.signing import load_key, signing_timestamp
from swarmctl.link.streams import StreamRequests
from swarmctl.link.transport import UdpTransport

VELOCITY_ONLY = 3527  # type_mask: ignore position, acceleration, yaw, yaw rate (0x0DC7)
ARDUPILOT_GUIDED = 4
PX4_OFFBOARD = 6 << 16  # custom_mode = main << 16 | sub << 24, OFFBOARD main mode 6
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
ON_GROUND = mav.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mav.MAV_LANDED_STATE_IN_AIR
TAKING_OFF = mav.MAV_LANDED_STATE_TAKEOFF
LANDING = mav.MAV_LANDED_STATE_LANDING
# s a flight command (arm, take-off, land) is re-sent for, the telemetry deciding when it took
# effect: on a lossy link a fixed number of tries gives up while the vehicle is fine
COMMAND_DEADLINE = 30.0
# refusals worth another try: the vehicle may not be ready yet
_RETRYABLE = (mav.MAV_RESULT_TEMPORARILY_REJECTED, mav.MAV_RESULT_FAILED)
STREAM_DEADLINE = 4.0  # s the agent waits for its stream requests to show in the telemetry
LANDED_STATE_HZ = 2.0
# streams autopilots send by default that the agent never reads (switched off on its link)
UNUSED_STREAMS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                  mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT,
                  mav.MAVLINK_MSG_ID_BATTERY_STATUS, mav.MAVLINK_MSG_ID_HOME_POSITION,
                  mav.MAVLINK_MSG_ID_MISSION_CURRENT)


def _one_frame(data: bytes) -> bool:
    """Whether a datagram holds exactly one whole MAVLink frame (2: header 10, payload, CRC 2,
    signature 13 when flagged; 1: header 6, payload, CRC 2)."""
    if len(data) < 8:
        return False
    if data[0] == 0xFD:
        return len(data) == 12 + data[1] + (13 if data[2] & 0x01 else 0)
    return data[0] == 0xFE and len(data) == 8 + data[1]


def _signed(frame) -> bool:
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & 0x01)


class _MAVLink(mav.MAVLink):
    """pymavlink's parser with the signature checked before the replay timestamp, as the C
    library's ``mavlink_signature_check`` does. pymavlink records a stream's timestamp before
    comparing signatures, so one forged frame with a far-future timestamp would make every
    genuine frame of that stream look like a replay (a denial of service by anyone who can
    reach the port)."""

    NEW_STREAM_WINDOW = 6000 * 1000  # a new stream may lag our clock by 60 s (10 us units)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        import hashlib

        s = self.signing
        h = hashlib.sha256()
        h.update(s.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = s.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay (or a reordered datagram)
        if last is None and timestamp + self.NEW_STREAM_WINDOW < s.timestamp:
            return False  # a new stream more than a minute old
        s.stream_timestamps[stream] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True


def _result_name(result: int) -> str:
    try:
        return mav.enums["MAV_RESULT"][result].name
    except (KeyError, AttributeError):
        return f"result {result}"


def _message_name(msgid: int) -> str:
    cls = mav.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else f"message {msgid}"


def _command_name(command: int) -> str:
    try:
        return mav.enums["MAV_CMD"][command].name
    except (KeyError, AttributeError):
        return f"command {command}"


class Vehicle:
    """One vehicle over one UDP link. Call :meth:`poll` often (it never blocks)."""

    def __init__(self, config: VehicleConfig, origin: Origin, shared_origin: bool = False) -> None:
        self.config = config
        self.origin = origin
        self.shared_origin = shared_origin
        self.signing = config.signing_key is not None
        key = load_key(config.signing_key, config.sysid) if self.signing else None
        self.transport = UdpTransport(config.url, config.peer)
        self.mav = _MAVLink(None, srcSystem=config.source_system,
                            srcComponent=config.source_component)
        self.mav.robust_parsing = True
        if key is not None:  # what mavutil's setup_signing does, on our MAVLink object
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = key, True, 0
            s.timestamp = signing_timestamp()
            s.allow_unsigned_callback = None  # nothing unsigned is accepted from the vehicle
        self._t0 = time.monotonic()
        # telemetry (swarm frame ENU), updated by poll()
        self.position: tuple[float, float, float] | None = None
        self.velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.position_time = 0.0  # time.time() when the newest position arrived
        self.home: tuple[float, float, float] | None = None  # first position heard
        self.armed = False
        self.custom_mode: int | None = None
        self.landed_state: int | None = None
        self.last_heartbeat = 0.0  # time.monotonic()
        self.heartbeats = 0
        self.acks: dict[int, tuple[int, float]] = {}  # command -> (result, monotonic time)
        self.foreign = 0  # frames from other systems
        self.bad = 0  # undecodable bytes
        self.unsigned = 0  # with a signing key: unsigned (or MAVLink 1) frames dropped
        self.badsig = 0  # with a signing key: wrong signature or replayed timestamp, dropped
        self.setpoints_sent = 0
        self._last_own_heartbeat = 0.0
        self.streams = StreamRequests()
        self.statustexts: list[str] = []

    # ------------------------------------------------------------------ receive
    def poll(self) -> int:
        """Read and apply every frame waiting on the socket; returns how many were applied."""
        applied = 0
        now_mono = time.monotonic()
        transport = self.transport
        signer = self.mav if self.signing else None
        for data, addr in transport.recv_all():
            if not transport.admit(addr):  # read in the same batch as the frame that locked it
                continue
            if transport.locked and self.mav.buf_len() == 0:  # the hot message, struct-decoded
                fast = decode_position(data, signer)
                if fast is not None and fast[0] == self.config.sysid:
                    self.streams.heard(POSITION_ID, now_mono)
                    if not self.shared_origin:
                        self._position_int(fast[2])
                    applied += 1
                    continue
            applied += self._parse(data, addr, now_mono)
        self._own_heartbeat(now_mono)
        if self.streams.pending:
            self._send_streams(now_mono)
        return applied

    def _parse(self, data: bytes, addr, now_mono: float) -> int:
        """pymavlink's decode of one datagram; how many frames of the vehicle it applied."""
        applied = 0
        transport = self.transport
        try:
            if _one_frame(data) and self.mav.buf_len() == 0:
                # the usual datagram (one whole frame): pymavlink's decode() without its
                # byte-wise parser, which costs half as much again per message
                msgs = (self.mav.decode(bytearray(data)),)
            else:
                msgs = self.mav.parse_buffer(data) or ()
        except Exception as exc:  # a bad CRC/length, a bad signature, a corrupt frame
            self._reject(str(exc), data)
            return 0
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self._reject(str(msg.reason), msg.data)
                continue
            if msg.get_srcSystem() != self.config.sysid:
                self.foreign += 1
                continue
            if not transport.locked:
                transport.lock(addr)  # the vehicle: from now on the link's only peer
            self._apply(msg, now_mono)
            applied += 1
        return applied

    def _reject(self, reason: str, frame) -> None:
        if self.signing and "signature" in reason:
            if _signed(frame):
                self.badsig += 1
            else:
                self.unsigned += 1
        else:
            self.bad += 1

    def link_counters(self) -> dict[str, int]:
        """Frames and datagrams dropped on this link, by reason (for status and logs)."""
        return {"spoofed": self.transport.spoofed, "unsigned": self.unsigned,
                "badsig": self.badsig, "foreign": self.foreign, "bad": self.bad}

    def _apply(self, msg, now_mono: float) -> None:
        mid = msg.get_msgId()
        self.streams.heard(mid, now_mono)
        if mid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not self.shared_origin:
                self._position_int((0, msg.lat, msg.lon, msg.alt, 0, msg.vx, msg.vy, msg.vz))
        elif mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if self.shared_origin:
                self._set_position(ned_to_enu(msg.x, msg.y, msg.z),
                                   ned_to_enu(msg.vx, msg.vy, msg.vz))
        elif mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.get_srcComponent() == self.config.compid:
                self.armed = bool(msg.base_mode & ARMED)
                self.custom_mode = msg.custom_mode
                self.last_heartbeat = now_mono
                self.heartbeats += 1
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            self.acks[msg.command] = (msg.result, now_mono)
        elif mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self.landed_state = msg.landed_state
        elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            self.statustexts = (self.statustexts + [str(msg.text)])[-20:]

    def _position_int(self, f: tuple[int, ...]) -> None:
        """GLOBAL_POSITION_INT's fields in wire order (time_boot_ms, lat, lon, alt,
        relative_alt, vx, vy, vz, ...) -> position and velocity in the swarm frame."""
        o = self.origin
        self._set_position(
            global_to_enu(f[1] * 1e-7, f[2] * 1e-7, f[3] * 1e-3, o.lat, o.lon, o.alt),
            ned_to_enu(f[5] * 0.01, f[6] * 0.01, f[7] * 0.01))

    def _set_position(self, p: tuple[float, float, float], v: tuple[float, float, float]) -> None:
        self.position = p
        self.velocity = v
        self.position_time = time.time()
        if self.home is None:
            self.home = p

    def _own_heartbeat(self, now_mono: float) -> None:
        # 1 Hz heartbeat: tells a udpout vehicle where we are, and keeps GCS failsafes quiet
        if now_mono - self._last_own_heartbeat >= 1.0:
            self._last_own_heartbeat = now_mono
            self._send(self.mav.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                                 mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    # ------------------------------------------------------------------ send
    def _send(self, msg) -> bool:
        if self.signing:
            self._keep_signing_clock()
        return self.transport.send(msg.pack(self.mav))

    def _keep_signing_clock(self) -> None:
        # at least the wall clock: an idle link's timestamps must not fall a minute behind
        s = self.mav.signing
        s.timestamp = max(s.timestamp, signing_timestamp())

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def send_velocity(self, vx: float, vy: float, vz: float) -> bool:
        """Velocity-only SET_POSITION_TARGET_LOCAL_NED from an ENU velocity (m/s)."""
        if self.signing:
            self._keep_signing_clock()
        ok = self.transport.send(encode_setpoint(
            self.mav, self._boot_ms(), self.config.sysid, self.config.compid,
            mav.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0.0, 0.0, 0.0, vy, vx, -vz,
            0.0, 0.0, 0.0, 0.0, 0.0))
        self.setpoints_sent += ok
        return ok

    # ------------------------------------------------------------------ bounded waits
    def wait_until(self, predicate: Callable[[], bool], timeout: float, what: str,
                   during: Callable[[], None] | None = None, step: float = 0.05) -> None:
        """Poll until ``predicate()``; LinkError naming ``what`` after ``timeout`` seconds.

        ``during`` runs on every iteration (stream setpoints, publish state while waiting).
        """
        deadline = time.monotonic() + timeout
        while True:
            self.poll()
            if predicate():
                return
            if during is not None:
                during()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkError(
                    f"vehicle {self.config.sysid} at {self.config.url}: timed out after "
                    f"{timeout:g} s waiting for {what}"
                )
            self.transport.wait_readable(min(step, remaining))

    def wait_heartbeat(self, timeout: float | None = None) -> None:
        timeout = self.config.heartbeat_timeout if timeout is None else timeout
        start = self.heartbeats
        try:
            self.wait_until(lambda: self.heartbeats > start, timeout, "a HEARTBEAT")
        except LinkError as exc:
            raise LinkError(
                f"{exc} from sysid {self.config.sysid}; is the vehicle/emulator running and "
                f"sending to {self.config.url}? (check vehicle.url and the sysid)"
            ) from None

    def heartbeat_age(self) -> float:
        return time.monotonic() - self.last_heartbeat if self.heartbeats else float("inf")

    def command(self, command: int, *params: float, timeout: float | None = None,
                during: Callable[[], None] | None = None,
                done: Callable[[], bool] | None = None, deadline: float | None = None) -> None:
        """COMMAND_LONG, re-sent every ``timeout`` s until it is ACKed ACCEPTED; LinkError if it
        is refused or nothing answers. Without ``done``: ``command_retries`` attempts. With
        ``done`` (what the vehicle's telemetry shows once the command took effect): the
        telemetry is the truth — attempts go on until ``deadline`` s (on a lossy link ACKs get
        lost), and a refusal or a lost ACK after which ``done()`` holds is success (a take-off
        re-sent after a lost ACK is refused "already flying")."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        timeout = self.config.command_timeout if timeout is None else timeout
        name = _command_name(command)
        attempts = self.config.command_retries
        end = time.monotonic() + (deadline if deadline is not None else math.inf)
        attempt = 0
        while done is not None and time.monotonic() < end or done is None and attempt < attempts:
            if done is not None and done():
                return
            result = self._attempt(command, p, attempt, timeout, name, during, done)
            attempt += 1
            if result == mav.MAV_RESULT_ACCEPTED or (done is not None and done()):
                return
            if result is not None and (done is None or result not in _RETRYABLE):
                raise LinkError(
                    f"vehicle {self.config.sysid}: {name} refused with {_result_name(result)}"
                    + (f" ({self.statustexts[-1]})" if self.statustexts else ""))
        raise LinkError(
            f"vehicle {self.config.sysid} at {self.config.url}: no COMMAND_ACK for {name} after "
            f"{attempt} tries of {timeout:g} s; is the link up (or the host overloaded: raise "
            "vehicle.command_timeout)?")

    def _attempt(self, command: int, p: list[float], attempt: int, timeout: float, name: str,
                 during: Callable[[], None] | None,
                 done: Callable[[], bool] | None) -> int | None:
        """Send once and wait for its ACK (or for ``done``); the result, or None (no ACK)."""
        self.acks.pop(command, None)  # so only an ACK to this attempt counts
        self._send(self.mav.command_long_encode(
            self.config.sysid, self.config.compid, command, min(attempt, 255), *p))

        def answered() -> bool:
            ack = self.acks.get(command)
            return (ack is not None and ack[0] != mav.MAV_RESULT_IN_PROGRESS) or (
                done is not None and done())

        try:
            self.wait_until(answered, timeout, f"COMMAND_ACK of {name}", during=during)
        except LinkError:
            return None
        ack = self.acks.get(command)
        return None if ack is None else ack[0]

    # ------------------------------------------------------------------ telemetry streams
    def set_streams(self, rates: dict[int, float]) -> None:
        """Ask for these stream rates (msgid -> Hz, 0 = off), all at once; :meth:`poll` re-sends
        the requests the telemetry does not confirm (link/streams.py). Never blocks."""
        self.streams.want(rates)
        self._send_streams(time.monotonic())

    def _send_streams(self, now_mono: float) -> None:
        c = self.config
        for msgid, interval in self.streams.due(now_mono):
            self._send(self.mav.command_long_encode(
                c.sysid, c.compid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval,
                0, 0, 0, 0, 0))

    def wait_streams(self, timeout: float, during: Callable[[], None] | None = None
                     ) -> dict[str, bool]:
        """Wait (at most ``timeout`` s) until every stream asked for is confirmed by the
        telemetry or given up; stream name -> confirmed. A stream not confirmed is not fatal
        (the vehicle keeps its default rate)."""
        with contextlib.suppress(LinkError):
            self.wait_until(lambda: not self.streams.pending, timeout, "the telemetry rates",
                            during=during)
        return {_message_name(m): ok for m, ok in self.streams.confirmed().items()}

    def request_telemetry(self, rate_hz: float, timeout: float = STREAM_DEADLINE,
                          during: Callable[[], None] | None = None) -> dict[str, bool]:
        """The streams the agent reads: its position message at the control rate and
        EXTENDED_SYS_STATE at 2 Hz (:meth:`landed_state_stream` switches it off in flight);
        the others a vehicle sends by default off (decoding them costs CPU every tick).
        HEARTBEAT keeps the vehicle's own 1 Hz. Waits up to ``timeout`` s (0: not at all) for
        the telemetry to confirm them; stream name -> confirmed."""
        used, unused = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        if self.shared_origin:
            used, unused = unused, used
        rates = {used: rate_hz, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: LANDED_STATE_HZ,
                 unused: 0.0}
        rates.update(dict.fromkeys(UNUSED_STREAMS, 0.0))
        self.set_streams(rates)
        return self.wait_streams(timeout, during) if timeout > 0 else {}

    def landed_state_stream(self, on: bool) -> None:
        """EXTENDED_SYS_STATE at 2 Hz (around take-off and landing) or off (in flight, where
        the agent does not read it). Never blocks."""
        self.set_streams({mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: LANDED_STATE_HZ if on else 0.0})

    # ------------------------------------------------------------------ flight
    @property
    def offboard_mode(self) -> int:
        return PX4_OFFBOARD if self.config.flavour == "px4" else ARDUPILOT_GUIDED

    def in_offboard_mode(self) -> bool:
        if self.custom_mode is None:
            return False
        if self.config.flavour == "px4":
            return (self.custom_mode >> 16) & 0xFF == 6
        return self.custom_mode == ARDUPILOT_GUIDED

    def set_offboard(self, timeout: float = 5.0, during: Callable[[], None] | None = None,
                     deadline: float = COMMAND_DEADLINE) -> None:
        """GUIDED (ArduPilot) or OFFBOARD (PX4: setpoints must already stream, see ``during``)."""
        mode = (6, 0) if self.config.flavour == "px4" else (ARDUPILOT_GUIDED,)
        self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *mode,
                     during=during, done=self.in_offboard_mode, deadline=deadline)
        name = "OFFBOARD" if self.config.flavour == "px4" else "GUIDED"
        self.wait_until(self.in_offboard_mode, timeout, f"the heartbeat to report {name}",
                        during=during)

    def arm(self, timeout: float = 5.0, during: Callable[[], None] | None = None,
            deadline: float = COMMAND_DEADLINE) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, during=during,
                     done=lambda: self.armed, deadline=deadline)
        self.wait_until(lambda: self.armed, timeout, "the heartbeat to report armed", during=during)

    def disarm(self, timeout: float = 5.0, during: Callable[[], None] | None = None) -> None:
        """Disarm (not forced: the autopilot refuses in flight)."""
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, during=during)
        self.wait_until(lambda: not self.armed, timeout, "the heartbeat to report disarmed",
                        during=during)

    def takeoff(self, relative_altitude: float, during: Callable[[], None] | None = None,
                deadline: float = COMMAND_DEADLINE) -> None:
        """ArduPilot NAV_TAKEOFF: p7 = altitude relative to home (needs GUIDED and armed); done
        once the vehicle reports itself taking off or in the air."""
        self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, relative_altitude,
                     during=during, deadline=deadline,
                     done=lambda: self.landed_state in (TAKING_OFF, IN_AIR))

    def land(self, during: Callable[[], None] | None = None,
             deadline: float = COMMAND_DEADLINE) -> None:
        """NAV_LAND; done once the vehicle reports itself landing or on the ground."""
        self.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), 0, 0, 0, during=during,
                     deadline=deadline, done=lambda: self.landed_state == LANDING
                     or self.on_ground())

    def on_ground(self) -> bool:
        return self.landed_state == ON_GROUND or (self.heartbeats > 0 and not self.armed)

    def close(self) -> None:
        self.transport.close()
