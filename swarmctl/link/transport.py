"""A non-blocking UDP datagram transport for one MAVLink link (no pymavlink here).

``udpin:HOST:PORT`` binds HOST:PORT (without SO_REUSEADDR, so a second process on the same port is
an error rather than silent traffic theft) and replies to the newest sender; ``udpout:HOST:PORT``
sends to HOST:PORT from an ephemeral port.
"""

from __future__ import annotations

import errno
import select
import socket

from swarmctl.link.config import parse_url
from swarmctl.link.errors import LinkError


class UdpTransport:
    def __init__(self, url: str) -> None:
        scheme, host, port = parse_url(url)
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer: tuple[str, int] | None = None
        try:
            if scheme == "udpin":
                self.sock.bind((host, port))
            else:
                self.peer = (host, port)
                self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "", 0))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(
                    f"vehicle link {url}: port {port} is already in use (another agent or client "
                    "on the same vehicle port?); give each agent its own vehicle.url port"
                ) from None
            raise LinkError(f"vehicle link {url}: cannot bind: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.sent = 0
        self.received = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        """Send one datagram; False if there is no peer yet (udpin before the first packet)."""
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # e.g. ECONNREFUSED after an ICMP port unreachable: retry next time
            return False
        self.sent += 1
        return True

    def recv_all(self, max_datagrams: int = 256) -> list[bytes]:
        """Every datagram waiting now (never blocks)."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP errors surface here on Linux; ignore and keep reading
                continue
            self.peer = addr
            self.received += 1
            out.append(data)
        return out

    def wait_readable(self, timeout: float) -> bool:
        if timeout <= 0:
            return False
        readable, _, _ = select.select([self.sock], [], [], timeout)
        return bool(readable)

    def close(self) -> None:
        self.sock.close()
