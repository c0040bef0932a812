"""Telemetry stream requests (SET_MESSAGE_INTERVAL) confirmed by the telemetry itself.

A COMMAND_ACK does not say which SET_MESSAGE_INTERVAL it answers (every ACK carries the same
command id), and on a lossy link requests and ACKs get lost. So requests go out together, and the
vehicle's actual stream is the truth: a request is confirmed by what arrives after it has had
time to take effect (``SETTLE`` s), and re-sent while it is not.

- on at R Hz: one arrival after SETTLE for a slow stream (R < ``FAST`` Hz); for a fast stream at
  least 3 arrivals spanning >= 2 periods at a rate within [R/2, 1.5 R] (a loss of up to half the
  frames still confirms; the old default rate of the stream does not);
- off: no arrival during ``QUIET`` s after SETTLE; an arrival later (the request was lost, or the
  vehicle restored its default) makes the request pending again, so it is re-sent.

A request sent ``MAX_TRIES`` times without a confirmation is given up (the vehicle refuses it or
cannot do it): it stays unconfirmed and is not sent again.

No pymavlink here: link/vehicle.py sends the requests this module says are due.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SETTLE = 0.15  # s: transit + the vehicle's reaction + datagrams already under way
QUIET = 0.5  # s without a frame of a stream switched off that confirm it
FAST = 5.0  # Hz from which a stream's rate, not only its presence, is checked
RETRY_MIN = 0.3  # s between two sendings of an unconfirmed request (at least)
MAX_TRIES = 10  # sendings of one request without a confirmation before it is given up


def interval_us(rate_hz: float) -> float:
    """SET_MESSAGE_INTERVAL's param2 for a rate: 1e6 / rate µs, -1 (off) for 0 Hz."""
    return 1e6 / rate_hz if rate_hz > 0 else -1.0


@dataclass
class _Want:
    rate: float
    sent: float = float("-inf")  # monotonic time of the last sending
    arrivals: list[float] = field(default_factory=list)  # after sent + SETTLE
    confirmed: bool = False
    tries: int = 0  # sendings since the last confirmation
    sends: int = 0
    given_up: bool = False  # MAX_TRIES sendings unconfirmed: the vehicle does not do it

    def retry_after(self) -> float:
        if self.rate <= 0:
            return SETTLE + QUIET
        return SETTLE + max(RETRY_MIN, 2.5 / self.rate)


class StreamRequests:
    """The streams asked for (msgid -> Hz, 0 = off) and which ones the telemetry confirms."""

    def __init__(self) -> None:
        self.wants: dict[int, _Want] = {}
        self.pending: set[int] = set()  # requested, not (or no longer) confirmed
        self.resent = 0  # sendings after the first (loss, or a vehicle restoring defaults)

    def want(self, rates: dict[int, float]) -> None:
        """Ask for these rates (the next :meth:`due` returns them)."""
        for mid, rate in rates.items():
            self.wants[mid] = _Want(float(rate))
            self.pending.add(mid)

    def heard(self, mid: int, now: float) -> None:
        """A frame of stream ``mid`` arrived at ``now`` (monotonic s)."""
        w = self.wants.get(mid)
        if w is None or w.given_up or now < w.sent + SETTLE:
            return
        if w.rate <= 0:  # a frame of a stream that should be off: ask again
            if w.confirmed:
                w.confirmed, w.tries = False, 0
            w.sent = float("-inf")
            self.pending.add(mid)
        elif mid in self.pending:
            w.arrivals.append(now)
            if self._rate_ok(w):
                w.confirmed, w.tries = True, 0
                self.pending.discard(mid)

    @staticmethod
    def _rate_ok(w: _Want) -> bool:
        a = w.arrivals
        if w.rate < FAST:
            return True
        if len(a) < 3 or a[-1] - a[0] < 2.0 / w.rate:
            return False
        rate = (len(a) - 1) / (a[-1] - a[0])
        return 0.5 * w.rate <= rate <= 1.5 * w.rate

    def due(self, now: float) -> list[tuple[int, float]]:
        """The requests to send now, as (msgid, interval µs); confirms quiet off-streams."""
        out = []
        for mid in tuple(self.pending):
            w = self.wants[mid]
            if now < w.sent + w.retry_after():
                continue
            if w.rate <= 0 and w.sent > float("-inf"):
                w.confirmed, w.tries = True, 0  # quiet for QUIET s after SETTLE
                self.pending.discard(mid)
                continue
            if w.tries >= MAX_TRIES:
                w.given_up = True
                self.pending.discard(mid)
                continue
            self.resent += w.sends > 0
            w.sent, w.arrivals, w.tries, w.sends = now, [], w.tries + 1, w.sends + 1
            out.append((mid, interval_us(w.rate)))
        return out

    def confirmed(self) -> dict[int, bool]:
        return {mid: w.confirmed for mid, w in self.wants.items()}
