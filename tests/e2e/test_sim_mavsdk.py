"""Unmodified MAVSDK (4.x native binding) connects, arms, takes off and flies the emulator."""

from __future__ import annotations

import sys
import textwrap

import pytest

from sim.testing import emulator_command, read_ready, read_truth, write_config
from tests.helpers import free_udp_port

pytestmark = pytest.mark.e2e
pytest.importorskip("mavsdk")

# Runs in its own process so that the native library can be killed with it.
FLIGHT = textwrap.dedent("""
    import csv, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw

    url, truth = sys.argv[1], sys.argv[2]

    def wait_truth(cond, timeout=30.0):
        # the emulator's truth.csv (flushed every second): wait on the vehicle, not the clock
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with open(truth) as f:
                if any(cond(r) for r in csv.DictReader(f)):
                    return
            time.sleep(0.3)
        raise SystemExit("truth never met the condition")

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    print("connect", sdk.add_any_connection(url), flush=True)
    system = sdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "no autopilot"
    print("system", flush=True)
    action = Action(system)
    action.set_takeoff_altitude(3.0)
    for attempt in range(20):
        try:
            action.arm()
            break
        except Exception as exc:
            print("arm retry", exc, flush=True)
            time.sleep(0.5)
    print("armed", flush=True)
    action.takeoff()
    print("takeoff", flush=True)
    wait_truth(lambda r: float(r.get("up") or 0) > 2.8)
    offboard = Offboard(system)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    print("offboard", flush=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        time.sleep(0.05)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    time.sleep(1.5)
    offboard.stop()
    print("landing", flush=True)
    action.land()
    print("done", flush=True)
""")


def test_mavsdk_arms_takes_off_and_flies(processes, tmp_path):
    port = free_udp_port()
    cfg = write_config(tmp_path / "sim.json", {"vehicles": [{"ports": {"client": port}}],
                                               "local_base": 0, "gcs_port": 0})
    sim = processes.start(emulator_command("--config", str(cfg), "--run-dir",
                                           str(tmp_path / "run")), stderr=None)
    info = read_ready(sim)
    script = tmp_path / "flight.py"
    script.write_text(FLIGHT)
    client = processes.start([sys.executable, str(script), info["vehicles"][0]["mavsdk_url"],
                              str(tmp_path / "run" / "truth.csv")])
    out, _ = client.communicate(timeout=120)
    assert client.returncode == 0 and "done" in out, out
    sim.terminate()
    assert sim.wait(timeout=15) == 0
    rows = read_truth(tmp_path / "run")
    top = max(float(r["up"]) for r in rows)
    assert 2.7 < top < 3.3, top
    north = max(float(r["north"]) for r in rows)
    assert 2.0 < north < 4.5, north          # ~1 m/s for 3 s, then stopped
    assert {"GUIDED", "LAND"} <= {r["mode"] for r in rows}
