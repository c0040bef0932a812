"""Compact, versioned binary messages of the swarm bus (little-endian ``struct``).

Every payload starts with a 4-byte header ``b"SW" | version u8 | type u8``. Times are UNIX seconds
(``time.time()``, float64) on the shared clock; positions/velocities are float64 in the swarm frame
(ENU, metres, m/s, always 3 components: 2D formations carry their altitude in z).

Decoders raise :class:`DecodeError` for anything that is not exactly one of our messages
(foreign bytes, another version, truncated or padded, non-finite numbers); receivers count and drop.
"""

from __future__ import annotations

import enum
import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

from swarmctl.bus.errors import DecodeError

MAGIC = b"SW"
VERSION = 4
_HEADER = struct.Struct("<2sBB")


class MsgType(enum.IntEnum):
    STATE = 1
    MODE = 2
    STATUS = 3
    REQUEST = 4
    REPLY = 5
    COMMAND = 6


class Command(enum.IntEnum):
    """The overall command carried by a ModeCommand / AgentCommand."""

    FLY = 0  # follow the mode's field
    HOLD = 1  # zero velocity, position hold
    LAND = 2  # land and exit
    EXIT = 3  # AgentCommand only: land if airborne, then exit the process


class Phase(enum.IntEnum):
    """The agent's state machine, reported in AgentStatus."""

    CONNECTING = 0
    WAITING_NEIGHBOURS = 1
    TAKEOFF = 2
    FLYING = 3
    HOLD = 4  # flying, but commanded or forced (stale neighbour) to hold
    LANDING = 5
    LANDED = 6
    STOPPED = 7
    FAILED = 8
    VEHICLE_LOST = 9  # flying, but the own vehicle's telemetry is older than stale_after


class StateFlags(enum.IntFlag):
    AIRBORNE = 1
    HOLD = 2  # zero-velocity hold (commanded or stale neighbour)
    STALE = 4  # at least one neighbour older than stale_after
    SPEED_CLIPPED = 8  # this tick's command was clipped by the speed limit
    FENCE_CLIPPED = 16  # ... or by the geofence
    LANDING = 32
    OVERLOADED = 64  # left real-time scheduling: the host cannot keep up (neighbours follow)
    GCS_LOST = 128  # no ground station heard for gcs_lost_after s: holding (or landing)
    AVOIDING = 256  # this tick's command was changed by the collision-avoidance filter
    AVOID_ON = 512  # this vehicle runs the filter: it takes half of each pair's constraint


class RequestKind(enum.IntEnum):
    MODE = 1  # switch to mode `name` with `params`
    LAND = 2
    HOLD = 3
    GET_MODE = 4  # reply carries the current ModeCommand
    PING = 5


# ---------------------------------------------------------------- messages


class AgentState(NamedTuple):
    """Immutable like the other messages; a NamedTuple because every agent builds several a
    tick and a NamedTuple is much cheaper to build than a frozen dataclass."""

    id: int
    seq: int
    t: float  # tick time the state was sampled for
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    flags: int = 0


@dataclass(frozen=True)
class ModeCommand:
    """A mode: field v = T p + t in the body frame of p*, from the first tick >= activate_at.

    ``epoch`` is the publishing ground station's generation (its start time, whole seconds):
    modes are ordered by (epoch, seq), so a restarted GCS, whose seq starts again at 1, is
    obeyed."""

    seq: int
    issued: float
    activate_at: float
    name: str
    command: Command
    T: tuple[tuple[float, ...], ...]  # m x m
    t: tuple[float, ...]  # m
    epoch: int = 0

    @property
    def dimension(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class AgentStatus:
    id: int
    seq: int
    t: float
    phase: Phase
    mode_seq: int
    ticks: int
    speed_clips: int
    fence_clips: int
    stale_ticks: int
    dropped: int  # malformed/foreign payloads received and dropped
    overruns: int  # ticks that started late by more than one period
    latency_last: float  # s, newest neighbour state received -> setpoint sent
    latency_max: float  # s, max since the previous status
    stale: tuple[int, ...] = ()  # ids of neighbours currently older than stale_after
    note: str = ""
    avoid_ticks: int = 0  # ticks whose command the collision-avoidance filter changed
    nearest: float = math.inf  # m, the nearest vehicle the agent senses (inf: none sensed)
    # frames and datagrams its vehicle link refused since it started, by LINK_DROP_KINDS
    link_drops: tuple[int, ...] = (0,) * 5

    @property
    def link_drop_counts(self) -> dict[str, int]:
        """The vehicle link's refusals by kind (LINK_DROP_KINDS), the non-zero ones."""
        return {k: n for k, n in zip(LINK_DROP_KINDS, self.link_drops, strict=True) if n}


# What an agent's vehicle link refuses (link/vehicle.py Vehicle.link_counters): datagrams from
# another endpoint than its vehicle's, unsigned frames, bad signatures (wrong key or replay),
# frames of another system id, and bytes that are not MAVLink.
LINK_DROP_KINDS = ("spoofed", "unsigned", "badsig", "foreign", "bad")


@dataclass(frozen=True)
class Request:
    seq: int
    t: float
    kind: RequestKind
    name: str = ""
    params: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class Reply:
    seq: int  # the request's seq
    t: float
    ok: bool
    message: str = ""
    mode: ModeCommand | None = None


@dataclass(frozen=True)
class AgentCommand:
    seq: int
    t: float
    command: Command
    target: int = 0  # 0 = every agent


Message = AgentState | ModeCommand | AgentStatus | Request | Reply | AgentCommand

# ---------------------------------------------------------------- helpers

_STATE = struct.Struct("<2sBBHHId6d")
_MODE_HEAD = struct.Struct("<IIddBB")
_STATUS_HEAD = struct.Struct("<HIdBIIIIIIIffB")
_STATUS_TAIL = struct.Struct("<If5I")
_REQUEST_HEAD = struct.Struct("<IdBB")
_REPLY_HEAD = struct.Struct("<IdB")
_COMMAND = struct.Struct("<IdBH")
_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_D = struct.Struct("<d")


def _header(kind: MsgType) -> bytes:
    return _HEADER.pack(MAGIC, VERSION, kind)


def _str8(text: str, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 255:
        raise ValueError(f"{what} is {len(raw)} bytes long; at most 255 bytes of UTF-8 fit")
    return _U8.pack(len(raw)) + raw


def _str16(text: str) -> bytes:
    raw = text.encode("utf-8")[:65535]
    return _U16.pack(len(raw)) + raw


class _Reader:
    """Bounds-checked cursor over a payload; any overrun is a DecodeError."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes, pos: int) -> None:
        self.buf = buf
        self.pos = pos

    def unpack(self, st: struct.Struct) -> tuple:
        end = self.pos + st.size
        if end > len(self.buf):
            raise DecodeError("truncated payload")
        out = st.unpack_from(self.buf, self.pos)
        self.pos = end
        return out

    def take(self, n: int) -> bytes:
        end = self.pos + n
        if end > len(self.buf):
            raise DecodeError("truncated payload")
        out = self.buf[self.pos : end]
        self.pos = end
        return out

    def str8(self) -> str:
        return self._text(self.unpack(_U8)[0])

    def str16(self) -> str:
        return self._text(self.unpack(_U16)[0])

    def _text(self, n: int) -> str:
        try:
            return self.take(n).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DecodeError("string field is not UTF-8") from exc

    def floats(self, n: int) -> tuple[float, ...]:
        st = struct.Struct(f"<{n}d")
        values = self.unpack(st)
        if not all(map(math.isfinite, values)):
            raise DecodeError("non-finite number")
        return values

    def end(self) -> None:
        if self.pos != len(self.buf):
            raise DecodeError(f"{len(self.buf) - self.pos} trailing bytes")


def _enum(kind, value: int, what: str):
    """value as a member of the IntEnum `kind`, or DecodeError naming what it was."""
    try:
        return kind(value)
    except ValueError as exc:
        raise DecodeError(f"unknown {what} {value}") from exc


def _check_header(buf: bytes, kind: MsgType | None = None) -> MsgType:
    if len(buf) < _HEADER.size:
        raise DecodeError("payload shorter than the header")
    magic, version, mtype = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise DecodeError("foreign payload (bad magic)")
    if version != VERSION:
        raise DecodeError(f"message version {version}, this build reads version {VERSION}")
    found = _enum(MsgType, mtype, "message type")
    if kind is not None and found != kind:
        raise DecodeError(f"expected a {kind.name} message, got {found.name}")
    return found


def _as_bytes(payload: object) -> bytes:
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, bytearray | memoryview):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise DecodeError(f"payload of type {type(payload).__name__} is not bytes")


# ---------------------------------------------------------------- encoders


def encode_state(s: AgentState) -> bytes:
    return pack_state(s.id, s.seq, s.t, s.position, s.velocity, s.flags)


def pack_state(agent_id: int, seq: int, t: float, position, velocity, flags: int) -> bytes:
    """:func:`encode_state` of the fields, without an AgentState (the agent's every tick)."""
    p, v = position, velocity
    return _STATE.pack(MAGIC, VERSION, MsgType.STATE, agent_id, flags, seq & 0xFFFFFFFF, t,
                       p[0], p[1], p[2], v[0], v[1], v[2])


def encode_mode(m: ModeCommand) -> bytes:
    dim = len(m.t)
    if len(m.T) != dim or any(len(row) != dim for row in m.T):
        raise ValueError(f"mode {m.name!r}: T must be {dim}x{dim} to match t of length {dim}")
    flat = [float(v) for row in m.T for v in row] + [float(v) for v in m.t]
    return (
        _header(MsgType.MODE)
        + _MODE_HEAD.pack(m.seq, m.epoch, m.issued, m.activate_at, int(m.command), dim)
        + _str8(m.name, "mode name")
        + struct.pack(f"<{len(flat)}d", *flat)
    )


def encode_status(s: AgentStatus) -> bytes:
    if len(s.stale) > 255:
        raise ValueError("at most 255 stale neighbours fit in a status")
    if len(s.link_drops) != len(LINK_DROP_KINDS):
        raise ValueError(f"link_drops holds {len(LINK_DROP_KINDS)} counts {LINK_DROP_KINDS}")
    return (
        _header(MsgType.STATUS)
        + _STATUS_HEAD.pack(
            s.id, s.seq, s.t, int(s.phase), s.mode_seq, s.ticks, s.speed_clips, s.fence_clips,
            s.stale_ticks, s.dropped, s.overruns, s.latency_last, s.latency_max, len(s.stale),
        )
        + struct.pack(f"<{len(s.stale)}H", *s.stale)
        + _str16(s.note)
        + _STATUS_TAIL.pack(s.avoid_ticks, s.nearest,
                            *(min(int(n), 0xFFFFFFFF) for n in s.link_drops))
    )


def encode_request(r: Request) -> bytes:
    if len(r.params) > 255:
        raise ValueError("at most 255 parameters fit in a request")
    out = [_header(MsgType.REQUEST), _REQUEST_HEAD.pack(r.seq, r.t, int(r.kind), len(r.params))]
    out.append(_str8(r.name, "request name"))
    for key, value in r.params:
        out.append(_str8(key, "parameter name"))
        out.append(_D.pack(float(value)))
    return b"".join(out)


def encode_reply(r: Reply) -> bytes:
    mode = encode_mode(r.mode) if r.mode is not None else b""
    return (
        _header(MsgType.REPLY)
        + _REPLY_HEAD.pack(r.seq, r.t, int(bool(r.ok)))
        + _str16(r.message)
        + _U16.pack(len(mode))
        + mode
    )


def encode_command(c: AgentCommand) -> bytes:
    return _header(MsgType.COMMAND) + _COMMAND.pack(c.seq, c.t, int(c.command), c.target)


def encode(msg: Message) -> bytes:
    """Encode any message."""
    return _ENCODERS[type(msg)](msg)


# ---------------------------------------------------------------- decoders


def decode_state(payload: object) -> AgentState:
    """Hot path: one fixed-size struct, checked in one go."""
    buf = _as_bytes(payload)
    if len(buf) != _STATE.size:
        _check_header(buf, MsgType.STATE)
        raise DecodeError(f"STATE payload is {len(buf)} bytes, expected {_STATE.size}")
    magic, version, mtype, aid, flags, seq, t, x, y, z, vx, vy, vz = _STATE.unpack(buf)
    if magic != MAGIC or version != VERSION or mtype != MsgType.STATE:
        _check_header(buf, MsgType.STATE)
    isfinite = math.isfinite
    if not (isfinite(t) and isfinite(x) and isfinite(y) and isfinite(z) and isfinite(vx)
            and isfinite(vy) and isfinite(vz)):
        raise DecodeError("non-finite number in STATE")
    if aid == 0:
        raise DecodeError("STATE from agent id 0")
    return AgentState(aid, seq, t, (x, y, z), (vx, vy, vz), flags)


def _decode_mode_body(r: _Reader) -> ModeCommand:
    seq, epoch, issued, activate_at, command, dim = r.unpack(_MODE_HEAD)
    if not (math.isfinite(issued) and math.isfinite(activate_at)):
        raise DecodeError("non-finite time in MODE")
    if dim not in (2, 3):
        raise DecodeError(f"MODE dimension {dim}, expected 2 or 3")
    cmd = _enum(Command, command, "MODE command")
    if cmd == Command.EXIT:
        raise DecodeError("EXIT is not a mode command")
    name = r.str8()
    flat = r.floats(dim * dim + dim)
    T = tuple(tuple(flat[a * dim : (a + 1) * dim]) for a in range(dim))
    return ModeCommand(seq, issued, activate_at, name, cmd, T, tuple(flat[dim * dim :]), epoch)


def decode_mode(payload: object) -> ModeCommand:
    buf = _as_bytes(payload)
    _check_header(buf, MsgType.MODE)
    r = _Reader(buf, _HEADER.size)
    out = _decode_mode_body(r)
    r.end()
    return out


def decode_status(payload: object) -> AgentStatus:
    buf = _as_bytes(payload)
    _check_header(buf, MsgType.STATUS)
    r = _Reader(buf, _HEADER.size)
    head = r.unpack(_STATUS_HEAD)
    aid, seq, t, phase, mode_seq, ticks, sc, fc, st, dr, ov, ll, lm, n_stale = head
    ph = _enum(Phase, phase, "STATUS phase")
    if not math.isfinite(t):
        raise DecodeError("non-finite time in STATUS")
    stale = r.unpack(struct.Struct(f"<{n_stale}H"))
    note = r.str16()
    avoid, nearest, *link = r.unpack(_STATUS_TAIL)
    r.end()
    if math.isnan(nearest):
        raise DecodeError("NaN nearest distance in STATUS")
    return AgentStatus(aid, seq, t, ph, mode_seq, ticks, sc, fc, st, dr, ov, ll, lm, stale, note,
                       avoid, nearest, tuple(link))


def decode_request(payload: object) -> Request:
    buf = _as_bytes(payload)
    _check_header(buf, MsgType.REQUEST)
    r = _Reader(buf, _HEADER.size)
    seq, t, kind, n_params = r.unpack(_REQUEST_HEAD)
    k = _enum(RequestKind, kind, "request kind")
    name = r.str8()
    params = []
    for _ in range(n_params):
        key = r.str8()
        (value,) = r.unpack(_D)
        params.append((key, value))
    r.end()
    return Request(seq, t, k, name, tuple(params))


def decode_reply(payload: object) -> Reply:
    buf = _as_bytes(payload)
    _check_header(buf, MsgType.REPLY)
    r = _Reader(buf, _HEADER.size)
    seq, t, ok = r.unpack(_REPLY_HEAD)
    message = r.str16()
    (n_mode,) = r.unpack(_U16)
    mode = decode_mode(r.take(n_mode)) if n_mode else None
    r.end()
    return Reply(seq, t, bool(ok), message, mode)


def decode_command(payload: object) -> AgentCommand:
    buf = _as_bytes(payload)
    _check_header(buf, MsgType.COMMAND)
    r = _Reader(buf, _HEADER.size)
    seq, t, command, target = r.unpack(_COMMAND)
    cmd = _enum(Command, command, "command")
    r.end()
    return AgentCommand(seq, t, cmd, target)


_ENCODERS = {
    AgentState: encode_state,
    ModeCommand: encode_mode,
    AgentStatus: encode_status,
    Request: encode_request,
    Reply: encode_reply,
    AgentCommand: encode_command,
}
_DECODERS = {
    MsgType.STATE: decode_state,
    MsgType.MODE: decode_mode,
    MsgType.STATUS: decode_status,
    MsgType.REQUEST: decode_request,
    MsgType.REPLY: decode_reply,
    MsgType.COMMAND: decode_command,
}


def decode(payload: object) -> Message:
    """Decode any message by its header type."""
    buf = _as_bytes(payload)
    return _DECODERS[_check_header(buf)](buf)


@dataclass
class DropCounter:
    """Counts payloads dropped by a receiver, by reason (the DecodeError message)."""

    total: int = 0
    reasons: Counter = field(default_factory=Counter)

    def drop(self, reason: str) -> None:
        self.total += 1
        self.reasons[reason] += 1
