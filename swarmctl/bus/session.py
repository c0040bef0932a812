"""The bus port: the one module that drives the Zenoh API.

``with open_bus(config, what="agent 3") as bus:`` opens a session and always closes it, with every
publisher, subscriber, queryable and liveliness token declared through it undeclared first (a
declared callback subscriber keeps the interpreter from exiting otherwise). Callers get plain
``bytes`` payloads and ``str`` keys, never Zenoh's types:

* ``bus.publisher(key)`` -> ``.put(payload)``; ``bus.put(key, payload)`` for a one-off message;
* ``bus.subscribe(key, on_message)``: ``on_message(key, payload)`` on a Zenoh thread;
* ``bus.ring(key, depth)``: a latest-values buffer that Zenoh fills without waking any Python
  thread; the owner drains it (``take``/``drain``) when it wants the data (control loops, the GCS)
  and may undeclare it early (``close``: a subscription that moves);
* ``bus.queryable(key, answer)``: ``answer(payload or None) -> bytes`` replied on ``key``;
  ``bus.query(key, payload, timeout)`` -> the replies' payloads (bounded);
* ``bus.token(key)``, ``bus.watch_presence(key_expr, on_change)`` (liveliness with history) and
  ``bus.present(key, timeout)``.

A peer whose connect endpoint is unreachable opens *without error* and retries silently, so
``open_bus`` checks that at least one remote session is reachable before returning.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import zenoh

from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.security import SessionSecurity

OnMessage = Callable[[str, bytes], None]


@dataclass
class Remotes:
    """Who this session sees (zenoh ids as strings)."""

    routers: list[str] = field(default_factory=list)
    peers: list[str] = field(default_factory=list)


class Publisher:
    """A declared publisher of one key; ``put`` sends one payload."""

    __slots__ = ("put",)

    def __init__(self, publisher) -> None:
        self.put: Callable[[bytes], None] = publisher.put


class Ring:
    """The newest ``depth`` messages of one key expression, filled by Zenoh's receive thread
    (no Python thread wakes per message); when full, the oldest are overwritten."""

    def __init__(self, subscriber) -> None:
        self._recv = subscriber.try_recv
        self._undeclare = subscriber.undeclare
        self.closed = False

    def close(self) -> None:
        """Undeclare the subscriber now (a moving subscription); idempotent. The session
        closes every ring it still holds anyway."""
        if not self.closed:
            self.closed = True
            _quietly(self._undeclare)

    def take(self) -> tuple[str, bytes] | None:
        """The oldest waiting message as (key, payload), or None when empty or closed."""
        if self.closed:
            return None
        try:
            sample = self._recv()
        except zenoh.ZError:  # the subscriber is being undeclared (shutting down)
            return None
        if sample is None:
            return None
        return str(sample.key_expr), sample.payload.to_bytes()

    def drain(self, handle: OnMessage) -> int:
        """Hand every waiting message to ``handle(key, payload)``; returns how many."""
        taken = 0
        while (msg := self.take()) is not None:
            handle(*msg)
            taken += 1
        return taken


class Bus:
    """One open Zenoh session and everything declared on it (see the module docstring)."""

    def __init__(self, session, config: BusConfig, what: str) -> None:
        self._session = session
        self.config = config
        self.what = what
        self._declared = contextlib.ExitStack()
        self.callback_errors = 0  # exceptions raised by subscriber callbacks (Zenoh swallows them)

    # ---------------------------------------------------------------- declarations
    def _keep(self, declaration, undeclare: Callable[[], None] | None = None):
        self._declared.callback(_quietly, undeclare or declaration.undeclare)
        return declaration

    def publisher(self, key: str, express: bool = False) -> Publisher:
        """``express``: send at once instead of batching (latency over throughput)."""
        return Publisher(self._keep(self._session.declare_publisher(key, express=express)))

    def put(self, key: str, payload: bytes) -> None:
        self._session.put(key, payload)

    def subscribe(self, key: str, on_message: OnMessage) -> None:
        """Call ``on_message(key, payload)`` on a Zenoh thread for every message on ``key``;
        an exception it raises is counted in ``callback_errors`` (the subscriber keeps going)."""
        def deliver(sample) -> None:
            try:
                on_message(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                self.callback_errors += 1

        self._keep(self._session.declare_subscriber(key, deliver))

    def ring(self, key: str, depth: int) -> Ring:
        sub = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(depth))
        ring = Ring(sub)
        self._keep(sub, ring.close)
        return ring

    def queryable(self, key: str, answer: Callable[[bytes | None], bytes | None]) -> None:
        """Answer queries on ``key`` with ``answer(query payload or None)`` (None: no reply)."""
        def on_query(query) -> None:
            payload = query.payload
            try:
                reply = answer(None if payload is None else payload.to_bytes())
            except Exception:
                self.callback_errors += 1
                return
            if reply is not None:
                query.reply(key, reply)

        self._keep(self._session.declare_queryable(key, on_query))

    def query(self, key: str, payload: bytes | None = None, timeout: float = 1.0) -> list[bytes]:
        """Every reply's payload to one query on ``key`` (bounded by ``timeout`` s)."""
        replies = self._session.get(key, payload=payload, timeout=timeout)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    def token(self, key: str) -> Declaration:
        """Declare a liveliness token: present until ``close()`` or the session closes."""
        return Declaration(self._keep(self._session.liveliness().declare_token(key)))

    def watch_presence(self, key_expr: str, on_change: Callable[[str, bool], None]):
        """``on_change(key, alive)`` for every liveliness token matching ``key_expr``, those
        already present included; returns a handle whose ``close()`` stops watching."""
        def deliver(sample) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self.callback_errors += 1

        sub = self._session.liveliness().declare_subscriber(key_expr, deliver, history=True)
        return Declaration(self._keep(sub))

    def present(self, key: str, timeout: float = 1.0) -> bool:
        """Whether a liveliness token matching ``key`` is present (a bounded query)."""
        replies = self._session.liveliness().get(key, timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    # ---------------------------------------------------------------- connectivity
    def remotes(self) -> Remotes:
        info = self._session.info
        return Remotes([str(z) for z in info.routers_zid()], [str(z) for z in info.peers_zid()])

    def wait_connected(self, timeout: float) -> Remotes:
        """Wait (bounded) until the session sees a router or a peer; BusError otherwise."""
        deadline = time.monotonic() + timeout
        while True:
            seen = self.remotes()
            if seen.routers or seen.peers:
                return seen
            if time.monotonic() >= deadline:
                raise BusError(
                    f"no Zenoh router or peer reachable for {self.what} after {timeout:g} s; "
                    "check that the hub/router is running and that bus.connect points at its "
                    "listen endpoint")
            time.sleep(0.01)

    def close(self) -> None:
        """Undeclare everything (newest first), then close the session; idempotent."""
        if self._session is None:
            return
        self._declared.close()
        session, self._session = self._session, None
        _quietly(session.close)


class Declaration:
    """Something declared on the bus that its owner may withdraw early (``close``)."""

    def __init__(self, declared) -> None:
        self._declared = declared

    def close(self) -> None:
        _quietly(self._declared.undeclare)


def _quietly(close: Callable[[], None]) -> None:
    try:
        close()
    except zenoh.ZError:  # already undeclared, or the session closed under it
        pass


def connect(config: BusConfig, check: bool = True, what: str = "the bus",
            security: SessionSecurity | None = None) -> Bus:
    """Open a session (the caller closes it: prefer ``with open_bus(...)``). With ``check`` and
    connect endpoints, wait up to ``connect_timeout`` for a remote session. ``security``: this
    process's identity (credentials, TLS, access control; swarmctl/bus/security.py); a refusal
    names the identity, its files and the fix."""
    conf = config.zenoh_config()
    if security is not None:
        security.apply(conf)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        if security is not None and config.connect:  # refused by what it connects to
            raise security.refused(config.connect, exc) from None
        raise BusError(
            f"{what}: cannot open a Zenoh {config.mode} session (connect={list(config.connect)}, "
            f"listen={list(config.listen_endpoints)}): {exc}; check the endpoints and that the "
            "router is running / the listen port is free") from exc
    bus = Bus(session, config, what)
    try:
        if check and config.connect:
            bus.wait_connected(config.connect_timeout)
    except BusError as exc:
        bus.close()
        if security is not None:
            raise security.refused(config.connect, exc) from None
        raise
    except BaseException:
        bus.close()
        raise
    return bus


@contextlib.contextmanager
def open_bus(config: BusConfig, check: bool = True, what: str = "the bus",
             security: SessionSecurity | None = None) -> Iterator[Bus]:
    """``with open_bus(cfg) as bus:`` — see :func:`connect`; the session always closes."""
    bus = connect(config, check, what, security)
    try:
        yield bus
    finally:
        bus.close()
