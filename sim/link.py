"""One vehicle's UDP endpoint (on 127.0.0.1 by default): binds its own port, sends to a fixed
remote address and port.

Like PX4 SITL, the vehicle binds a local port and sends to the client's port, so a client listens
with `udpin:127.0.0.1:<client port>` (pymavlink/MAVProxy) or `udpin://127.0.0.1:<port>` (MAVSDK)
and replies to whatever address the datagrams came from. A frame the vehicle accepts from another
address also adds that address as a peer (up to MAX_PEERS), so `udpout:127.0.0.1:<vehicle port>`
works too. Faults (loss, latency, jitter) are applied here, in each direction.

Receiving is budgeted per tick, so that a flood on one socket costs only that socket:
  read      at most READ_BUDGET datagrams per socket per tick (the rest wait in the kernel
            buffer, which drops what does not fit; the kernel's count is read at `stats`);
  shape     a datagram must be whole MAVLink frames end to end (what every MAVLink-over-UDP
            sender writes), checked from the headers alone, before anything is parsed;
  parse     each sending address has a token bucket (SOURCE_RATE frames a tick, bursts up to
            SOURCE_BURST): a flooding address's surplus is dropped unparsed and counted, while the
            frames of other clients on the same socket are still read and acted on.
A socket that used its read budget leaves the selector until the next tick, so a flood never
turns the event loop into a busy loop; while it keeps doing so (`flooding`), its budget is
FLOOD_BUDGET, and the loop does not read it at all when a tick is due (sim/server.py): the
physics and everyone's telemetry come before a flood.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import socket
import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.config import Faults
from sim.errors import SimError

MAX_PEERS = 4
READ_BUDGET = 32     # datagrams per socket per tick (3 200/s at 100 Hz)
FLOOD_BUDGET = 4     # ... for a socket that used its whole budget in the previous tick
SOURCE_RATE = 8      # frames per sending address per tick (800/s at 100 Hz) ...
SOURCE_BURST = 64    # ... with bursts up to this many (a client's connect burst, a download)
MAX_SOURCES = 64     # addresses tracked per socket (past that the table starts afresh)
RCVBUF = 1 << 18     # bytes (the kernel doubles it): ~500 small datagrams
STX_V1, STX_V2 = 0xFE, 0xFD


def _in_order(last_due: float, delay: float) -> float:
    """When a datagram delayed by `delay` s from now is due on a link whose previous one is
    due at `last_due`: never before it. A link (a telemetry radio, a serial line, one UDP
    route) varies its latency but keeps the order; and MAVLink 2 signing refuses a frame older
    than the last of its stream as a replay, as ArduPilot and pymavlink do, so a jitter that
    reordered would drop most low-rate messages (heartbeats, ACKs) of a signed link."""
    return max(last_due, time.monotonic() + delay)


class DelayQueue:
    """Datagrams and frames waiting out their injected latency (one heap for the whole process)."""

    def __init__(self) -> None:
        self._heap: list = []
        self._count = itertools.count()

    def push(self, due: float, action, *args) -> None:
        heapq.heappush(self._heap, (due, next(self._count), action, args))

    def run_due(self, now: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, action, args = heapq.heappop(heap)
            action(*args)

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)


class Source:
    """Where a message came from: the endpoint, the sender's address and its MAVLink version
    (replies go back to that address in that version)."""

    __slots__ = ("ep", "addr", "v1")

    def __init__(self, ep: Endpoint | None, addr, v1: bool) -> None:
        self.ep, self.addr, self.v1 = ep, addr, v1


def whole_frames(data: bytes) -> int:
    """The number of MAVLink frames a datagram holds end to end, 0 if it is not that shape."""
    at, n, frames = 0, len(data), 0
    while at < n:
        stx = data[at]
        if stx == STX_V2:
            if at + 3 > n:
                return 0
            at += 12 + data[at + 1] + (13 if data[at + 2] & 1 else 0)
        elif stx == STX_V1:
            if at + 2 > n:
                return 0
            at += 8 + data[at + 1]
        else:
            return 0
        frames += 1
    return frames if at == n else 0


class Endpoint:
    """The socket of one vehicle on one link (offboard or GCS)."""

    def __init__(self, sysid: int, link: str, local_port: int, remote_port: int, faults: Faults,
                 rng, delays: DelayQueue, tlog=None, host: str = "127.0.0.1",
                 remote_host: str = "127.0.0.1") -> None:
        self.sysid = sysid
        self.link = link
        self.remote = (remote_host, remote_port)
        self.peers: list[tuple[str, int]] = [self.remote]
        self.faults = faults
        self.rng = rng
        self.delays = delays
        self.tlog = tlog
        self.faulty = bool(faults.loss_in or faults.loss_out or faults.latency or faults.jitter)
        self.due_out = self.due_in = 0.0  # when the newest delayed datagram each way is due
        self.alive = True
        self.sent = 0
        self.received = 0          # frames parsed and handed on
        self.datagrams = 0         # datagrams read from the socket
        self.malformed = 0         # datagrams that were not whole frames (or failed the CRC)
        self.over_budget = 0       # frames dropped unparsed: their sender was over its budget
        self.throttled_ticks = 0   # ticks in which the socket used its whole read budget
        self.tick = -1             # the tick the budgets below belong to
        self.exhausted_at = -2     # the last tick in which the read budget ran out
        self.flooding = False      # ... which was the previous tick
        self.budget = READ_BUDGET
        self.sources: dict = {}    # address -> (tokens, tick they were counted at)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: a port that anyone (even a pymavlink udpin socket) holds is a collision
        try:
            self.sock.bind((host, local_port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise SimError(
                    f"vehicle {sysid}: {link} link port {host}:{local_port} is already in use "
                    "(another emulator or client?); stop it, or move the layout with --base-port/"
                    "--local-base/--gcs-local-base or the vehicle's ports in the config") from None
            raise SimError(f"vehicle {sysid}: cannot bind {host}:{local_port}: {exc.strerror}; "
                           "choose another port") from None
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        # a client's bursts are tens of datagrams; a small buffer bounds what a flood leaves
        # queued (and so how late the vehicle's own client is served after it)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        self.local_port = self.sock.getsockname()[1]
        self.parser = self._new_parser()
        self.sendto = self.sock.sendto
        self._update_fast()

    @staticmethod
    def _new_parser():
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        return parser

    def _update_fast(self) -> None:
        """The fast path (one sendto, nothing else) holds when no fault, log or extra peer."""
        self.fast = self.alive and not self.faulty and self.tlog is None and len(self.peers) == 1

    def set_alive(self, alive: bool) -> None:
        self.alive = alive
        self._update_fast()

    def add_peer(self, addr) -> None:
        """An address that sent an accepted frame gets the link's traffic too."""
        if addr in self.peers:
            return
        if len(self.peers) >= MAX_PEERS:
            self.peers.pop(1)
        self.peers.append(addr)
        self._update_fast()

    # -- sending ---------------------------------------------------------------------------
    def send(self, frame: bytes, to=None) -> None:
        """A frame to every peer, or only to the address `to`."""
        if not self.alive:
            return
        if self.tlog is not None:
            self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)
        if self.faulty:
            f = self.faults
            if f.loss_out and self.rng.random() < f.loss_out:
                return
            delay = f.latency + (self.rng.random() * f.jitter if f.jitter else 0.0)
            if delay > 0:
                self.due_out = _in_order(self.due_out, delay)
                self.delays.push(self.due_out, self._send_now, frame, to)
                return
        self._send_now(frame, to)

    def _send_now(self, frame: bytes, to=None) -> None:
        for peer in (self.peers if to is None else (to,)):
            try:
                self.sock.sendto(frame, peer)
                self.sent += 1
            except OSError:
                # ECONNREFUSED from an earlier ICMP, or a full buffer: UDP may drop, so do we
                pass

    # -- receiving -------------------------------------------------------------------------
    def receive(self, handle, tick: int) -> bool:
        """Read waiting datagrams within tick `tick`'s budget; hand each decoded message to
        handle(msg, Source). False when the read budget is used up (the caller stops polling
        this socket until the next tick). Budgets start afresh when `tick` changes, so only
        the sockets that receive cost anything per tick."""
        if tick != self.tick:
            self.tick = tick
            self.flooding = self.exhausted_at == tick - 1
            self.budget = FLOOD_BUDGET if self.flooding else READ_BUDGET
        recvfrom = self.sock.recvfrom
        while self.budget > 0:
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return True
            except ConnectionRefusedError:
                continue  # an ICMP for an earlier send surfaces here on UDP: keep reading
            except OSError:
                return True
            self.budget -= 1
            self.datagrams += 1
            if not self.alive:
                continue
            frames = whole_frames(data)
            if not frames:
                self.malformed += 1
                continue
            tokens, at = self.sources.get(addr, (SOURCE_BURST, tick))
            tokens = min(SOURCE_BURST, tokens + (tick - at) * SOURCE_RATE)
            if tokens < frames:
                self.over_budget += frames
                self.sources[addr] = (tokens, tick)
                continue
            if len(self.sources) >= MAX_SOURCES and addr not in self.sources:
                self.sources = {}
            self.sources[addr] = (tokens - frames, tick)
            if self.faulty:
                f = self.faults
                if f.loss_in and self.rng.random() < f.loss_in:
                    continue
                delay = f.latency + (self.rng.random() * f.jitter if f.jitter else 0.0)
                if delay > 0:
                    self.due_in = _in_order(self.due_in, delay)
                    self.delays.push(self.due_in, self._deliver, data, addr, handle)
                    continue
            self._deliver(data, addr, handle)
        self.throttled_ticks += 1
        self.exhausted_at = tick
        return False

    def _deliver(self, data: bytes, addr, handle) -> None:
        if not self.alive:
            return
        # a UDP datagram holds whole frames: never let a truncated one swallow the next datagram
        parser = self.parser
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mav.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # garbage never crashes a vehicle; the parser resynchronises
            self.parser = self._new_parser()
            self.malformed += 1
            return
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        if not good:
            self.malformed += 1
            return
        for msg in good:
            self.received += 1
            buf = msg.get_msgbuf()
            if self.tlog is not None:
                self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
            handle(msg, Source(self, addr, buf[0] == STX_V1))

    def counters(self) -> dict[str, int]:
        return {"datagrams": self.datagrams, "frames": self.received,
                "malformed": self.malformed, "over_budget": self.over_budget,
                "throttled_ticks": self.throttled_ticks}

    def close(self) -> None:
        self.sock.close()


def kernel_drops() -> dict[int, int]:
    """Datagrams the kernel dropped per local UDP port on 127.0.0.1 (receive buffer full), from
    /proc/net/udp; empty where that file does not exist."""
    drops: dict[int, int] = {}
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                cols = line.split()
                host, port = cols[1].split(":")
                if host == "0100007F":
                    drops[int(port, 16)] = int(cols[-1])
    except (OSError, ValueError, IndexError, StopIteration):
        return {}
    return drops
