"""A non-blocking UDP datagram transport for one MAVLink link (no pymavlink here).

``udpin:HOST:PORT`` binds HOST:PORT (without SO_REUSEADDR, so a second process on the same port is
an error rather than silent traffic theft); ``udpout:HOST:PORT`` sends to HOST:PORT from an
ephemeral port.

The link has one peer, the vehicle, and holds on to it: for ``udpout`` it is the configured
address; for ``udpin`` it is ``peer`` if given (the vehicle's own ``HOST:PORT``), else the first
sender the link layer accepts (:meth:`lock`: the first valid, and when signing, correctly signed
frame from the vehicle's system id). Once locked, datagrams from any other address are dropped
and counted in ``spoofed``, and replies never go anywhere else: another local process cannot
feed the agent telemetry or pull its setpoints to itself.
"""

from __future__ import annotations

import errno
import select
import socket

from swarmctl.link.config import parse_url
from swarmctl.link.errors import LinkError

Address = tuple[str, int]


def resolve(host: str, port: int, where: str) -> Address:
    """An IPv4 (address, port) as ``recvfrom`` reports it (``localhost`` -> ``127.0.0.1``)."""
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise LinkError(f"{where}: cannot resolve {host!r}: {exc.strerror}") from None
    addr = info[0][4]
    return (str(addr[0]), int(addr[1]))


def parse_peer(peer: str, where: str = "vehicle.peer") -> Address:
    host, sep, port = str(peer).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkError(f"{where} {peer!r} is not HOST:PORT; write the vehicle's own UDP "
                        "endpoint, e.g. 127.0.0.1:14580")
    return resolve(host, int(port), where)


class UdpTransport:
    def __init__(self, url: str, peer: str | None = None) -> None:
        scheme, host, port = parse_url(url)
        self.url = url
        self.peer: Address | None = None
        self.locked = False
        if scheme == "udpout":
            if peer is not None:
                raise LinkError(f"vehicle link {url}: vehicle.peer is for udpin links only "
                                "(udpout already names the vehicle's address)")
            self.peer, self.locked = resolve(host, port, f"vehicle link {url}"), True
        elif peer is not None:
            self.peer, self.locked = parse_peer(peer), True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if scheme == "udpin":
                self.sock.bind((host, port))
            else:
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
        self.spoofed = 0  # datagrams from another address than the locked peer (dropped)
        self.last_spoofer: Address | None = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def lock(self, addr: Address) -> None:
        """Make ``addr`` the link's only peer (first call wins; later calls change nothing)."""
        if not self.locked:
            self.peer, self.locked = (str(addr[0]), int(addr[1])), True

    def admit(self, addr: Address) -> bool:
        """Whether a datagram from ``addr`` belongs to the link (the ones that do not are
        counted in ``spoofed``); the link layer asks again for datagrams read before a lock."""
        if self.locked and addr != self.peer:
            self.spoofed += 1
            self.last_spoofer = addr
            return False
        return True

    def send(self, data: bytes) -> bool:
        """Send one datagram to the peer; False if there is none yet (udpin before the vehicle
        was heard)."""
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # e.g. ECONNREFUSED after an ICMP port unreachable: retry next time
            return False
        self.sent += 1
        return True

    def recv_all(self, max_datagrams: int = 256) -> list[tuple[bytes, Address]]:
        """Every datagram waiting now with its sender (never blocks); once locked, only the
        peer's (the others are counted in ``spoofed``)."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP errors surface here on Linux; ignore and keep reading
                continue
            if not self.admit(addr):
                continue
            self.received += 1
            out.append((data, addr))
        return out

    def wait_readable(self, timeout: float) -> bool:
        if timeout <= 0:
            return False
        readable, _, _ = select.select([self.sock], [], [], timeout)
        return bool(readable)

    def close(self) -> None:
        self.sock.close()
