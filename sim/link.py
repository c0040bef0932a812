"""One vehicle's UDP endpoint on 127.0.0.1: binds its own port, sends to a fixed remote port.

Like PX4 SITL, the vehicle binds a local port and sends to the client's port, so a client listens
with `udpin:127.0.0.1:<client port>` (pymavlink/MAVProxy) or `udpin://127.0.0.1:<port>` (MAVSDK)
and replies to whatever address the datagrams came from. A valid MAVLink frame arriving from
another address also adds that address as a peer, so `udpout:127.0.0.1:<vehicle port>` works too.
Faults (loss, latency, jitter) are applied here, in each direction.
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


class Endpoint:
    """The socket of one vehicle on one link (offboard or GCS)."""

    def __init__(self, sysid: int, link: str, local_port: int, remote_port: int, faults: Faults,
                 rng, delays: DelayQueue, tlog=None) -> None:
        self.sysid = sysid
        self.link = link
        self.remote = ("127.0.0.1", remote_port)
        self.peers: list[tuple[str, int]] = [self.remote]
        self.faults = faults
        self.rng = rng
        self.delays = delays
        self.tlog = tlog
        self.faulty = bool(faults.loss_in or faults.loss_out or faults.latency or faults.jitter)
        self.alive = True
        self.sent = 0
        self.received = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: a port that anyone (even a pymavlink udpin socket) holds is a collision
        try:
            self.sock.bind(("127.0.0.1", local_port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise SimError(
                    f"vehicle {sysid}: {link} link port 127.0.0.1:{local_port} is already in use "
                    "(another emulator or client?); stop it, or move the layout with --base-port/"
                    "--local-base/--gcs-local-base or the vehicle's ports in the config") from None
            raise SimError(f"vehicle {sysid}: cannot bind 127.0.0.1:{local_port}: {exc.strerror}; "
                           "choose another port") from None
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.local_port = self.sock.getsockname()[1]
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.sendto = self.sock.sendto
        self._update_fast()

    def _update_fast(self) -> None:
        """The fast path (one sendto, nothing else) holds when no fault, log or extra peer."""
        self.fast = self.alive and not self.faulty and self.tlog is None and len(self.peers) == 1

    def set_alive(self, alive: bool) -> None:
        self.alive = alive
        self._update_fast()

    # -- sending ---------------------------------------------------------------------------
    def send(self, frame: bytes) -> None:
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
                self.delays.push(time.monotonic() + delay, self._send_now, frame)
                return
        self._send_now(frame)

    def _send_now(self, frame: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(frame, peer)
                self.sent += 1
            except OSError:
                # ECONNREFUSED from an earlier ICMP, or a full buffer: UDP may drop, so do we
                pass

    # -- receiving -------------------------------------------------------------------------
    def receive(self, handle) -> None:
        """Read every waiting datagram; hand each decoded message to handle(msg, endpoint)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue  # an ICMP for an earlier send surfaces here on UDP: keep reading
            except OSError:
                return
            if not self.alive:
                continue
            f = self.faults
            if self.faulty:
                if f.loss_in and self.rng.random() < f.loss_in:
                    continue
                delay = f.latency + (self.rng.random() * f.jitter if f.jitter else 0.0)
                if delay > 0:
                    self.delays.push(time.monotonic() + delay, self._deliver, data, addr, handle)
                    continue
            self._deliver(data, addr, handle)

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
            msgs = self.parser.parse_buffer(data) or []
        except Exception:  # garbage never crashes a vehicle; the parser resynchronises
            self.parser = mav.MAVLink(None)
            self.parser.robust_parsing = True
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received += 1
            if addr not in self.peers:
                if len(self.peers) >= MAX_PEERS:
                    self.peers.pop(1)
                self.peers.append(addr)
                self._update_fast()
            if self.tlog is not None:
                self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
            handle(msg, self)

    def close(self) -> None:
        self.sock.close()
