"""A recording stand-in for the emulator's services, to test one Vehicle without sockets."""

from __future__ import annotations

import numpy as np

from sim.autopilot import ACCEPTED, AutopilotState, Vehicle
from sim.flavours import FLAVOURS
from sim.geo import Origin
from sim.physics import Fleet


class FakeIO:
    def __init__(self):
        self.events = []
        self.setpoints = []
        self.replies = []       # (src, msg)
        self.broadcasts = []    # msg
        self.texts = []         # (severity, text)
        self.homes = 0

    def event(self, sysid, event, detail):
        self.events.append(event)

    def setpoint(self, sysid, msg, applied, detail):
        self.setpoints.append((applied, detail))

    def heartbeat_now(self, row):
        pass

    def home_changed(self, row):
        self.homes += 1

    def mission_current_now(self, row):
        pass

    def reply(self, src, msg):
        self.replies.append((src, msg))

    def broadcast(self, row, msg):
        self.broadcasts.append(msg)

    def statustext(self, row, severity, text):
        self.texts.append((severity, text))

    def set_interval(self, row, src, msgid, interval):
        return ACCEPTED, ""

    def request_message(self, row, src, msgid):
        return ACCEPTED, ""

    def sent(self, kind):
        """Messages of one type sent back, replies and broadcasts in order."""
        return [m for _, m in self.replies if m.get_type() == kind] + \
            [m for m in self.broadcasts if m.get_type() == kind]


def vehicle(flavour="ardupilot", n=1, params=None, state_file=None, homes=None):
    f = FLAVOURS[flavour]
    homes = np.zeros((n, 3)) if homes is None else np.asarray(homes, float)
    fleet = Fleet(homes, np.zeros(n), np.zeros((n, 3)))
    state = AutopilotState(n, f.autopilot, homes)
    v = Vehicle(0, 1, f, fleet, state, Origin(), FakeIO(), params or {}, state_file)
    return v, fleet


def deliver(v, msg, src=None):
    """What the emulator's receive path does with a decoded frame: the gate, then handle."""
    if v.refuse(msg, src) is None:
        v.handle(msg, src)


def fly(v, fleet, seconds, dt=0.01, t0=None):
    """Step physics and the autopilot's 20 Hz checks together for `seconds` of simulated
    time, on a clock that starts at t0 (default: now)."""
    import time

    t = time.monotonic() if t0 is None else t0
    steps = int(round(seconds / dt))
    for k in range(steps):
        fleet.step(dt)
        t += dt
        if k % 5 == 0:
            v.tick(t)
    return t
