"""How far an agent's clock is off the ground station's, from its messages' stamps (pure).

Mode switches are scheduled by wall clock: the GCS stamps each mode with an activation time
`activation_margin` s ahead and every agent switches on that tick of its own clock, so an agent
whose clock is off by `d` switches `d` s early (ahead) or late (behind) in true time, and one more
than the margin ahead receives the mode after its activation time. Each status an agent sends
carries its own clock's time `t`; received at `rx` on the GCS's clock, `t - rx` is the offset
minus the transit delay (>= 0). The largest `t - rx` of the last `window` messages is the one
that waited least: the estimate (the minimum-delay filter of NTP's clock filter). Delays only
lower samples; a window that is all delay is a backlog delivered at once (a link back after a
cut, a receiver that stalled): its messages arrive much closer together than they were sent, so
a window whose arrivals span less than half its stamps is no evidence either way. A clock
ahead is certain (no delay raises a sample); "behind" cannot be told from a link that delays
every message by as much, and either way the agent receives modes that much late.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

WINDOW = 5  # statuses
MIN_SAMPLES = 3  # before any estimate


@dataclass
class ClockWatch:
    """One agent's clock offset estimate and whether it is over ``margin`` (with hysteresis:
    reported once over the margin, cleared once back under half of it)."""

    margin: float
    window: int = WINDOW
    off: bool = False
    samples: deque = field(init=False)

    def __post_init__(self) -> None:
        self.samples = deque(maxlen=self.window)

    @property
    def offset(self) -> float | None:
        """s the agent's clock is ahead of this one (negative: behind); None: too few samples,
        or a backlog (see the module's doc)."""
        if len(self.samples) < MIN_SAMPLES:
            return None
        (t0, rx0), (t1, rx1) = self.samples[0], self.samples[-1]
        if rx1 - rx0 < 0.5 * (t1 - t0):
            return None
        return max(t - rx for t, rx in self.samples)

    def offer(self, t: float, rx: float) -> str | None:
        """A message stamped `t` arrived at `rx`; returns "off" or "ok" when the verdict changes."""
        self.samples.append((t, rx))
        est = self.offset
        if est is None:
            return None
        if not self.off and abs(est) > self.margin:
            self.off = True
            return "off"
        if self.off and abs(est) < self.margin / 2:
            self.off = False
            return "ok"
        return None
