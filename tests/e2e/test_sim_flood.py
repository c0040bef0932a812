"""A 10 000 datagram/s flood on one vehicle's port (random bytes, then valid COMMAND_LONGs)
costs that vehicle only: the others keep their telemetry, the physics never skips a step,
nothing grows. Bounded: two 5 s floods from one niced sender, all on 127.0.0.1."""

from __future__ import annotations

import pytest

from sim import flood
from sim.link import READ_BUDGET

pytestmark = pytest.mark.e2e
NOMINAL_LPN = 50.0  # Hz, LOCAL_POSITION_NED on the offboard link


def test_a_flood_on_one_port_leaves_the_other_vehicles_on_time():
    r = flood.run(vehicles=4, rate=10_000, seconds=5.0, baseline=3.0)
    flood.report(r)  # the figures, in the test log
    quiet = min(NOMINAL_LPN, max(min(r[p]["lpn"][1:]) for p in ("baseline", "after")))
    for kind in ("random", "command"):
        p = r[kind]
        assert p["sent"]["rate"] > 8_000, p["sent"]                # the flood happened
        others = p["lpn"][1:]
        assert min(others) >= 0.95 * quiet, (kind, others, quiet)  # vehicles 2..N on time
        assert p["lpn"][0] >= 0.5 * NOMINAL_LPN, (kind, p["lpn"])  # vehicle 1 keeps half
        assert p["skipped_steps"] == 0, (kind, p)                  # physics never skipped
        rx = p["vehicle1_rx"]
        # every datagram is accounted for: read (then dropped or acted on) or dropped by the
        # kernel; the ones still queued at the snapshot are a buffer's worth at most
        assert rx["datagrams"] + rx["kernel_drops"] >= 0.8 * p["sent"]["sent"] * 4.7 / 5.5
        assert rx["datagrams"] <= READ_BUDGET * (p["ticks"] + 2)    # bounded work per tick
        assert p["delay_queue"] == 0 and p["errors"] == 0
        assert p["rss_growth_mb"] < 20, p["rss_growth_mb"]
    random, command = r["random"]["vehicle1_rx"], r["command"]["vehicle1_rx"]
    assert random["malformed"] >= 0.99 * random["datagrams"]        # dropped before parsing
    assert command["frames"] > 0                                     # parsed, within budget
