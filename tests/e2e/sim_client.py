"""A companion computer in a process of its own, for tests that kill it: pymavlink flies one
emulated vehicle (GUIDED, arm, take off), then keeps it hovering with zero-velocity setpoints at
10 Hz and a heartbeat at 1 Hz, as swarmctl's agent link does, until it is killed.

    python -m tests.e2e.sim_client URL ALTITUDE [--key FILE] [--sysid N]

Prints `flying` once the vehicle is up (bounded waits; exit code 1 with the reason otherwise).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("url")
    parser.add_argument("altitude", type=float)
    parser.add_argument("--key", help="signing key file (one passphrase line)")
    parser.add_argument("--sysid", type=int, default=1)
    args = parser.parse_args()
    m = mavutil.mavlink_connection(args.url, source_system=255, source_component=191)
    if args.key:
        phrase = open(args.key).read().strip()
        m.setup_signing(hashlib.sha256(phrase.encode()).digest(), sign_outgoing=True)
    if m.wait_heartbeat(timeout=20) is None:
        print("no heartbeat", flush=True)
        return 1

    def heartbeat() -> None:
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                             mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def until(what, cond, timeout=20.0, resend=None) -> None:
        deadline, last = time.monotonic() + timeout, 0.0
        while time.monotonic() < deadline:
            if resend and time.monotonic() - last > 1.0:
                last = time.monotonic()
                heartbeat()
                resend()
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == args.sysid and cond(msg):
                return
        print(f"timed out waiting for {what}", flush=True)
        sys.exit(1)

    cmd = lambda c, *p: (lambda: m.mav.command_long_send(args.sysid, 1, c, 0, *p,
                                                          *([0.0] * (7 - len(p)))))
    until("GUIDED", lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == 4,
          resend=cmd(176, 1, 4))
    until("armed", lambda x: x.get_type() == "HEARTBEAT" and x.base_mode & 128,
          resend=cmd(400, 1))
    until("the climb", lambda x: x.get_type() == "LOCAL_POSITION_NED"
          and -x.z > args.altitude - 0.3, timeout=40,
          resend=cmd(22, 0, 0, 0, 0, 0, 0, args.altitude))
    print("flying", flush=True)
    last_beat = 0.0
    while True:
        m.mav.set_position_target_local_ned_send(0, args.sysid, 1, 1, 3527, 0, 0, 0, 0, 0, 0,
                                                 0, 0, 0, 0, 0)
        if time.monotonic() - last_beat >= 1.0:
            last_beat = time.monotonic()
            heartbeat()
        while m.recv_match(blocking=False) is not None:
            pass
        time.sleep(0.1)


if __name__ == "__main__":
    sys.exit(main())
