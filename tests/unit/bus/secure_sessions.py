"""Opening Zenoh sessions with a SessionSecurity the way the session port is meant to
(swarmctl/bus/security.py), and waiting on deliveries without timing assumptions."""

from __future__ import annotations

import threading
import time

import zenoh

from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.security import SessionSecurity, refusal
from swarmctl.bus.session import Bus


def open_as(mode: str, security: SessionSecurity | None, listen=(), connect=(),
            timeout: float = 3.0, hint: str | None = None):
    conf = BusConfig(mode=mode, listen=tuple(listen), connect=tuple(connect), gossip=False,
                     connect_timeout=timeout).zenoh_config()
    if security is not None:
        security.apply(conf)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise refusal(security, connect, exc, hint) from None
    if connect:
        try:
            Bus(session, BusConfig(), "a test session").wait_connected(timeout)
        except BusError as exc:
            session.close()
            raise refusal(security, connect, exc, hint) from None
    return session


class Inbox:
    """Every sample a subscriber received: (key, payload), with a bounded wait."""

    def __init__(self, session, *keys: str) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cv = threading.Condition()
        self.subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample) -> None:
        with self._cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cv.notify_all()

    def payloads(self) -> set[bytes]:
        with self._cv:
            return {p for _, p in self.items}

    def wait_for(self, payload: bytes, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while payload not in {p for _, p in self.items}:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
            return True

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def deliver(publisher, key: str, payload: bytes, inbox: Inbox, timeout: float = 10.0) -> bool:
    """Put ``payload`` until ``inbox`` has it (a subscription needs a moment to propagate)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publisher.put(key, payload)
        if inbox.wait_for(payload, 0.1):
            return True
    return False


def replies(session, key: str, timeout: float = 1.0) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=timeout)
            if r.ok is not None]
