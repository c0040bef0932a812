"""The MAVLink Mission Protocol of one vehicle (upload, download, clear, partial lists, current
item) and the AUTO-mode executor of the stored mission.

Protocol (https://mavlink.io/en/services/mission.html), as ArduPilot's MissionItemProtocol and
PX4's MavlinkMissionManager answer it:
  upload    MISSION_COUNT n -> MISSION_REQUEST(_INT) 0..n-1 <- MISSION_ITEM(_INT) -> MISSION_ACK.
            A request is re-sent after 1 s of silence; after 8 s the upload is cancelled
            (MISSION_ACK OPERATION_CANCELLED). The new mission replaces the stored one only when
            every item has arrived and passed the checks (the flying vehicle never runs a
            half-uploaded mission). An item that fails a check ends the upload with the MISSION_ACK
            naming the problem: NO_SPACE (too many items), UNSUPPORTED (not a MAV_CMD),
            UNSUPPORTED_FRAME (a position item not in a global frame), INVALID_PARAM5_X/6_Y/7
            (latitude, longitude, altitude), ERROR (a DO_JUMP to nowhere), INVALID_SEQUENCE
            (an item other than the one requested; the upload goes on), DENIED (another client is
            uploading, or a download while uploading).
  download  MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST(_INT) seq -> the item in the
            same form (an out-of-range seq: MISSION_COUNT again and MISSION_ACK ERROR).
            An ArduPilot vehicle's count is at least 1: its home is always item 0.
  partial   MISSION_WRITE_PARTIAL_LIST start..end replaces (or appends) that range;
            MISSION_REQUEST_PARTIAL_LIST start..end (-1 = to the end) sends those items.
  clear     MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED.
  current   MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT; MISSION_CURRENT (streamed and on every
            change); MISSION_ITEM_REACHED when a navigation item completes.
Only the mission type (0) is stored: fence (1) and rally (2) uploads are refused with
MISSION_ACK UNSUPPORTED, and their downloads answer MISSION_COUNT 0 (there are none).
ArduPilot flavour: item 0 is home (an upload's item 0 is stored but reads back as the current
home, and execution starts at item 1), the vehicle asks with MISSION_REQUEST; PX4 flavour: item 0
is the first item, the vehicle asks with MISSION_REQUEST_INT. Both accept either item form.

Execution (AUTO / AUTO.MISSION): NAV_TAKEOFF, NAV_WAYPOINT and NAV_SPLINE_WAYPOINT (flown as
straight legs), NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, NAV_LAND, DO_JUMP,
DO_CHANGE_SPEED, DO_SET_HOME, CONDITION_YAW and the DO_LAND_START marker act; any other MAV_CMD is
skipped with a STATUSTEXT, as ArduPilot does with a command the vehicle type cannot run.
A waypoint is reached within the acceptance radius (ArduPilot WPNAV_RADIUS, Copter ignores
param2; PX4 param2 if > 0, else NAV_ACC_RAD, and NAV_MC_ALT_RAD vertically), then held for
param1 seconds. Latitude and longitude 0/0 mean "here", as both stacks read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

MISSION, FENCE, RALLY, ALL_TYPES = 0, 1, 2, 255
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE = 0, 1, 2, 3, 4
INVALID_X, INVALID_Y, INVALID_Z = 10, 11, 12
INVALID_SEQUENCE, DENIED, CANCELLED = 13, 14, 15
STATE_NONE, STATE_NOT_STARTED, STATE_ACTIVE, STATE_PAUSED, STATE_COMPLETE = 1, 2, 3, 4, 5

WAYPOINT, LOITER_UNLIM, LOITER_TIME, RTL, LAND, TAKEOFF = 16, 17, 19, 20, 21, 22
SPLINE_WAYPOINT, CONDITION_YAW, DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME = 82, 115, 177, 178, 179
DO_LAND_START = 189
POSITION_COMMANDS = {WAYPOINT, LOITER_UNLIM, 18, LOITER_TIME, LAND, TAKEOFF, SPLINE_WAYPOINT}
NAV_COMMANDS = POSITION_COMMANDS | {RTL}
GLOBAL_ABS, GLOBAL_REL, GLOBAL_TERRAIN = (0, 5), (3, 6), (10, 11)
GLOBAL_FRAMES = GLOBAL_ABS + GLOBAL_REL + GLOBAL_TERRAIN
LOCAL_FRAMES = (1, 4, 7, 8, 9, 20, 21)
REQUEST_RESEND, UPLOAD_TIMEOUT = 1.0, 8.0
MAX_ITEMS = {"ardupilot": 700, "px4": 2000}
ITEMS_PER_TICK = 16  # DO items run at once; a DO_JUMP loop never holds a tick longer
KNOWN_COMMANDS = frozenset(mav.enums["MAV_CMD"])


def command_name(command: int) -> str:
    e = mav.enums["MAV_CMD"].get(command)
    return e.name.removeprefix("MAV_CMD_") if e is not None else str(command)


@dataclass(frozen=True)
class Item:
    """One mission item in MISSION_ITEM_INT form (x/y: 1e-7 deg in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg) -> Item:
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":  # float form: convert as ArduPilot does
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4 if msg.frame in LOCAL_FRAMES else 1
            x = _int32(x * scale)
            y = _int32(y * scale)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), msg.param1, msg.param2, msg.param3, msg.param4,
                   int(x), int(y), msg.z, int(getattr(msg, "mission_type", 0)))

    def to_msg(self, target: tuple[int, int], as_int: bool, current: bool):
        if as_int:
            return mav.MAVLink_mission_item_int_message(
                target[0], target[1], self.seq, self.frame, self.command, int(current),
                self.autocontinue, self.param1, self.param2, self.param3, self.param4,
                self.x, self.y, self.z, self.mission_type)
        scale = 1e7 if self.frame in GLOBAL_FRAMES else 1e4 if self.frame in LOCAL_FRAMES else 1
        return mav.MAVLink_mission_item_message(
            target[0], target[1], self.seq, self.frame, self.command, int(current),
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x / scale, self.y / scale, self.z, self.mission_type)


def _int32(v: float) -> int:
    if not math.isfinite(v):
        return 2**31 - 1
    return int(max(-2**31, min(2**31 - 1, round(v))))


def check_item(item: Item, count: int, flavour: str) -> int:
    """MAV_MISSION_RESULT for storing this item in a mission of `count` items."""
    if item.command not in KNOWN_COMMANDS:
        return UNSUPPORTED
    if item.command in POSITION_COMMANDS:
        if item.frame not in GLOBAL_FRAMES:
            return UNSUPPORTED_FRAME
        if not -90e7 <= item.x <= 90e7:
            return INVALID_X
        if not -180e7 <= item.y <= 180e7:
            return INVALID_Y
        if not math.isfinite(item.z) or abs(item.z) > 100_000:
            return INVALID_Z
    if item.command == DO_JUMP:
        target = item.param1
        first = 1 if flavour == "ardupilot" else 0
        if not math.isfinite(target) or not first <= target < count:
            return ERROR
    return ACCEPTED


@dataclass
class Upload:
    """An upload in progress: who sends it, what is still missing."""

    partner: tuple[int, int]      # sysid, compid of the uploading client
    src: object                   # where requests and the final ACK go
    first: int
    last: int
    next: int
    staged: list[Item]
    as_int: bool
    last_request: float
    last_receive: float


class MissionProtocol:
    """Vehicle-side mission transfers and the stored mission (list of Items)."""

    def __init__(self, host, flavour: str) -> None:
        self.host = host   # reply(src, msg), broadcast(msg), text(sev, s), home_item(), changed()
        self.flavour = flavour
        self.items: list[Item] = []
        self.upload: Upload | None = None

    # -- what the vehicle answers --------------------------------------------------------------
    def handle(self, msg, src, now: float) -> bool:
        """Handle a mission message; False if it is not one."""
        kind = msg.get_type()
        handler = {
            "MISSION_COUNT": self._count, "MISSION_ITEM": self._item,
            "MISSION_ITEM_INT": self._item, "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST": self._request, "MISSION_REQUEST_INT": self._request,
            "MISSION_CLEAR_ALL": self._clear, "MISSION_WRITE_PARTIAL_LIST": self._write_partial,
            "MISSION_REQUEST_PARTIAL_LIST": self._request_partial,
            "MISSION_ACK": lambda m, s, t: None,  # the end of a download: nothing to do
        }.get(kind)
        if handler is None:
            return False
        handler(msg, src, now)
        return True

    def _ack(self, src, msg_or_partner, result: int, mission_type: int = MISSION) -> None:
        sysid, compid = (msg_or_partner if isinstance(msg_or_partner, tuple)
                         else (msg_or_partner.get_srcSystem(), msg_or_partner.get_srcComponent()))
        self.host.reply(src, mav.MAVLink_mission_ack_message(sysid, compid, result,
                                                             mission_type))

    @staticmethod
    def _partner(msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _type_ok(self, msg, src, upload: bool) -> bool:
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype == MISSION:
            return True
        if upload:
            name = {FENCE: "geofence", RALLY: "rally point"}.get(mtype, f"type {mtype}")
            self.host.text(4, f"Mission: {name} items are not supported")
            self._ack(src, msg, UNSUPPORTED, mtype)
        else:
            self.host.reply(src, mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, mtype))
        return False

    def _count(self, msg, src, now: float) -> None:
        if not self._type_ok(msg, src, upload=True):
            return
        if self.upload is not None and self.upload.partner != self._partner(msg):
            self._ack(src, msg, DENIED)
            return
        count = int(msg.count)
        limit = MAX_ITEMS[self.flavour]
        if count > limit:
            self.upload = None
            self.host.text(4, f"Only {limit} items are supported")
            self._ack(src, msg, NO_SPACE)
            return
        if count == 0:
            self.upload = None
            self._install([], src, msg)
            return
        self.upload = Upload(self._partner(msg), src, 0, count - 1, 0, [], self._ask_int(msg),
                             now, now)
        self._send_request()

    def _ask_int(self, msg) -> bool:
        return self.flavour != "ardupilot"

    def _write_partial(self, msg, src, now: float) -> None:
        if not self._type_ok(msg, src, upload=True):
            return
        start, end = int(msg.start_index), int(msg.end_index)
        n = len(self.items)
        if start < 0 or start > n or end < start or end > n or \
                end - start + 1 > MAX_ITEMS[self.flavour]:
            self.host.text(4, "Flight plan update rejected")
            self._ack(src, msg, ERROR)
            return
        if self.upload is not None and self.upload.partner != self._partner(msg):
            self._ack(src, msg, DENIED)
            return
        self.upload = Upload(self._partner(msg), src, start, end, start, list(self.items),
                             self._ask_int(msg), now, now)
        self._send_request()

    def _send_request(self) -> None:
        u = self.upload
        cls = mav.MAVLink_mission_request_int_message if u.as_int \
            else mav.MAVLink_mission_request_message
        self.host.reply(u.src, cls(u.partner[0], u.partner[1], u.next, MISSION))

    def _item(self, msg, src, now: float) -> None:
        u = self.upload
        if int(getattr(msg, "mission_type", 0)) != MISSION:
            return
        if u is None:
            return  # a late duplicate after the upload ended: nothing asked for it
        if self._partner(msg) != u.partner:
            self._ack(src, msg, DENIED)
            return
        if msg.seq == u.next - 1 and u.next > u.first:
            self._send_request()  # our request crossed a retransmission: ask again
            return
        if msg.seq != u.next:
            self._ack(src, msg, INVALID_SEQUENCE)
            return
        item = replace(Item.from_msg(msg), seq=u.next, mission_type=MISSION)
        total = max(len(u.staged), u.last + 1) if u.first else u.last + 1
        result = check_item(item, total, self.flavour)
        if result != ACCEPTED:
            self.upload = None
            self.host.text(4, f"Mission item {item.seq} ({command_name(item.command)}) "
                              f"rejected: {mav.enums['MAV_MISSION_RESULT'][result].name}")
            self._ack(src, msg, result)
            return
        if u.next < len(u.staged):
            u.staged[u.next] = item
        else:
            u.staged.append(item)
        u.next += 1
        u.last_receive = u.last_request = now
        if u.next > u.last:
            self.upload = None
            self._install(u.staged, src, msg)
        else:
            self._send_request()

    def _install(self, items: list[Item], src, msg) -> None:
        self.items = items
        self.host.changed()
        self.host.text(6, "Flight plan received")
        self._ack(src, msg, ACCEPTED)

    def tick(self, now: float) -> None:
        u = self.upload
        if u is None:
            return
        if now - u.last_receive > UPLOAD_TIMEOUT:
            self.upload = None
            self.host.text(4, "Mission upload timeout")
            self._ack(u.src, u.partner, CANCELLED)
        elif now - u.last_request > REQUEST_RESEND:
            u.last_request = now
            self._send_request()

    def count(self) -> int:
        """Items a download sees: ArduPilot's mission always holds home as item 0."""
        n = len(self.items)
        return max(n, 1) if self.flavour == "ardupilot" else n

    def _request_list(self, msg, src, now: float) -> None:
        if not self._type_ok(msg, src, upload=False):
            return
        if self.upload is not None:
            self._ack(src, msg, DENIED)
            return
        self.host.reply(src, mav.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), self.count(), MISSION))

    def item_for_download(self, seq: int) -> Item:
        if seq == 0 and self.flavour == "ardupilot":
            return self.host.home_item()
        return self.items[seq]

    def _request(self, msg, src, now: float) -> None:
        if not self._type_ok(msg, src, upload=False):
            return
        if self.upload is not None:
            self._ack(src, msg, DENIED)
            return
        seq = int(msg.seq)
        if not 0 <= seq < self.count():
            self.host.reply(src, mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), self.count(), MISSION))
            self._ack(src, msg, ERROR)
            return
        self._send_item(src, msg, seq, msg.get_type() == "MISSION_REQUEST_INT")

    def _send_item(self, src, msg, seq: int, as_int: bool) -> None:
        item = self.item_for_download(seq)
        self.host.reply(src, item.to_msg(self._partner(msg), as_int,
                                         seq == self.host.current_seq()))

    def _request_partial(self, msg, src, now: float) -> None:
        if not self._type_ok(msg, src, upload=False):
            return
        start, end = int(msg.start_index), int(msg.end_index)
        n = self.count()
        end = n - 1 if end == -1 else end
        if not 0 <= start <= end < n:
            self._ack(src, msg, ERROR)
            return
        for seq in range(start, end + 1):
            self._send_item(src, msg, seq, True)

    def _clear(self, msg, src, now: float) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        if self.upload is not None:
            self._ack(src, msg, DENIED, mtype)
            return
        if mtype in (MISSION, ALL_TYPES):
            self.items = []
            self.host.changed()
        self._ack(src, msg, ACCEPTED, mtype)


class Executor:
    """Runs the stored mission in AUTO through the vehicle's control primitives (`ctl`)."""

    def __init__(self, ctl, protocol: MissionProtocol, flavour: str) -> None:
        self.ctl = ctl    # Vehicle: fly_to, takeoff_to, land_at, start_rtl, rtl_done, ...
        self.protocol = protocol
        self.flavour = flavour
        self.first = 1 if flavour == "ardupilot" else 0
        self.current = self.first
        self.running = False
        self.started = False       # the current item has been started
        self.complete = False
        self.reached_at: float | None = None
        self.target = None         # ENU position the current nav item flies to
        self.jumps: dict[int, int] = {}

    @property
    def items(self) -> list[Item]:
        return self.protocol.items

    def has_mission(self) -> bool:
        return len(self.items) > self.first

    def first_nav(self) -> Item | None:
        for item in self.items[self.first:]:
            if item.command in NAV_COMMANDS:
                return item
        return None

    def state(self) -> tuple[int, int, int]:
        """(seq, total, MISSION_STATE) for MISSION_CURRENT."""
        n = len(self.items)
        total = max(n - self.first, 0) if self.flavour == "ardupilot" else n
        if not self.has_mission():
            return 0, total, STATE_NONE
        if self.complete:
            return self.current, total, STATE_COMPLETE
        if self.running:
            return self.current, total, STATE_ACTIVE
        started = self.current != self.first or self.started
        return self.current, total, STATE_PAUSED if started else STATE_NOT_STARTED

    def reset(self) -> None:
        self.current = self.first
        self.started = self.complete = False
        self.reached_at = None
        self.jumps = {}

    def mission_changed(self) -> None:
        """A new mission was stored: execution restarts from its first item."""
        self.reset()
        if self.running:
            self.running = self.has_mission()

    def start(self, restart: bool) -> None:
        """Enter AUTO: resume (or restart) the mission; a finished mission starts afresh."""
        if restart or self.complete or self.current >= len(self.items):
            self.reset()
        self.running = True
        self.started = False  # re-enter the current item (fly to it again)

    def stop(self) -> None:
        self.running = False

    def set_current(self, seq: int) -> bool:
        if self.flavour == "ardupilot" and seq == 0:
            seq = 1
        if not self.first <= seq < len(self.items):
            return False
        self.current = seq
        self.started = self.complete = False
        self.reached_at = None
        return True

    def tick(self, now: float) -> None:
        if not self.running or self.complete:
            return
        for _ in range(ITEMS_PER_TICK):
            if self.current >= len(self.items):
                self._finish()
                return
            item = self.items[self.current]
            if not self.started:
                self.started = True
                self.reached_at = None
                if not self._start(item, now):
                    self._advance(reached=False)
                    if self.complete:
                        return
                    continue
            if not self._verify(item, now):
                return
            self._advance(reached=item.command in NAV_COMMANDS)
            if self.complete:
                return

    def _advance(self, reached: bool) -> None:
        if reached:
            self.ctl.item_reached(self.current)
        self.current += 1
        self.started = False
        if self.current >= len(self.items):
            self._finish()
        else:
            self.ctl.current_changed()

    def _finish(self) -> None:
        if not self.complete:
            self.complete = True
            self.current = max(len(self.items) - 1, self.first)
            self.ctl.mission_complete()

    # -- one item -------------------------------------------------------------------------------
    def _start(self, item: Item, now: float) -> bool:
        """Start an item; False when it completes at once (DO items, skipped items)."""
        ctl, cmd = self.ctl, item.command
        self.ctl.text(6, f"Mission: {item.seq} {command_name(cmd)}")
        if cmd in (WAYPOINT, SPLINE_WAYPOINT, LOITER_TIME, LOITER_UNLIM):
            self.target = ctl.item_position(item)
            ctl.fly_to(self.target)
            return True
        if cmd == TAKEOFF:
            self.target = ctl.item_position(item)
            return ctl.takeoff_to(self.target[2])
        if cmd == LAND:
            ctl.land_at(None if item.x == 0 and item.y == 0 else ctl.item_position(item))
            return True
        if cmd == RTL:
            ctl.start_rtl()
            return True
        if cmd == DO_JUMP:
            self._jump(item)
            return False
        if cmd == DO_CHANGE_SPEED:
            ctl.change_speed(item.param1, item.param2)
            return False
        if cmd == DO_SET_HOME:
            ctl.set_home_from_item(item)
            return False
        if cmd == CONDITION_YAW:
            ctl.condition_yaw(item.param1, item.param2, item.param3, item.param4)
            return False
        if cmd == DO_LAND_START:
            return False
        ctl.text(4, f"Mission: {item.seq}: {command_name(cmd)} is not supported, skipped")
        return False

    def _jump(self, item: Item) -> None:
        repeat = item.param2
        target = int(item.param1) if math.isfinite(item.param1) else -1
        if not self.first <= target < len(self.items):
            self.ctl.text(4, f"Mission: {item.seq}: DO_JUMP to {target} is outside the mission")
            return
        if math.isfinite(repeat) and repeat >= 0:
            left = self.jumps.setdefault(item.seq, int(repeat))
            if left <= 0:
                return
            self.jumps[item.seq] = left - 1
        self.current = target - 1  # _advance moves on to the target

    def _verify(self, item: Item, now: float) -> bool:
        ctl, cmd = self.ctl, item.command
        if cmd in (WAYPOINT, SPLINE_WAYPOINT, LOITER_TIME, LOITER_UNLIM):
            if self.reached_at is None:
                if not ctl.reached(self.target, item.param2 if cmd == WAYPOINT else 0.0):
                    return False
                self.reached_at = now
            if cmd == LOITER_UNLIM:
                return False
            hold = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
            return now - self.reached_at >= hold
        if cmd == TAKEOFF:
            return ctl.takeoff_done()
        if cmd == LAND:
            return ctl.landed_and_stopped()
        if cmd == RTL:
            return ctl.rtl_done()
        return True
