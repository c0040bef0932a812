"""The emulator process: one event loop for N vehicles.

A selector waits on every vehicle socket and the control socket; a fixed-rate tick integrates
the physics for all vehicles at once (numpy), runs the autopilots' periodic checks, and sends the
telemetry that is due, one vectorised batch per message type and link. Rates are kept by
next_due += interval, so they hold on average even when a tick is late.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import ACCEPTED, DENIED, UNSUPPORTED, AutopilotState, Vehicle
from sim.config import SimConfig
from sim.flavours import FLAVOURS
from sim.link import DelayQueue, Endpoint
from sim.physics import Fleet
from sim.records import Records
from sim.telemetry import BY_ID, PACKERS, STREAMS, Reporter, landed_state

LINKS = ("offboard", "gcs")
CATCH_UP = 0.25  # s: a stream this far behind catches up; further behind, it skips
AUTOPILOT_VERSION_ID = 148
HOME_POSITION_ID = 242
# only what is true: MAVLINK2 | SET_POSITION_TARGET_LOCAL_NED | COMMAND_INT | PARAM_FLOAT
CAPABILITIES = 8192 | 128 | 8 | 2


BATCH_RECEIVE_FROM = 16  # vehicles: from this fleet size, sockets are read on the tick only
ALIGN_LEAD = 0.012  # s: a requested stream goes out this far before each multiple of its interval


def aligned_due(interval: float, now_unix: float, now_mono: float) -> float:
    """The first send time (monotonic clock) of a stream requested at `interval`: the next
    instant that is ALIGN_LEAD before a multiple of the interval on the UNIX clock.

    Every vehicle asked for the same rate then sends on the same emulator tick (one vectorised
    batch instead of one per tick for a slice of the fleet: a fifth of the packing work at 100
    vehicles x 20 Hz), and the frames land just before the agents' control ticks, which are
    multiples of their period on the same clock (position age ~ the lead, not up to a period).
    """
    if not math.isfinite(interval):
        return math.inf
    phase = (now_unix + ALIGN_LEAD) % interval
    return now_mono + (interval - phase) % interval


class Emulator:
    def __init__(self, cfg: SimConfig, run_dir: Path, out=None) -> None:
        self.cfg = cfg
        self.out = out or sys.stdout
        self.flavour = FLAVOURS[cfg.flavour]
        self.run_dir = run_dir
        self.n = n = len(cfg.vehicles)
        self.sysids = np.array([v.sysid for v in cfg.vehicles])
        self.row_of: dict[int, int] = {}
        for row, sysid in enumerate(self.sysids.tolist()):
            self.row_of.setdefault(sysid, row)
        self.rng = np.random.default_rng()
        self.start_mono = time.monotonic()
        self.start_unix = time.time()
        self.records = Records(run_dir, self.start_unix, self.start_mono)
        homes = np.array([v.home for v in cfg.vehicles], float)
        self.fleet = Fleet(homes, np.array([v.yaw_deg for v in cfg.vehicles]),
                           np.array([v.faults.wind for v in cfg.vehicles], float))
        self.state = AutopilotState(n, self.flavour.autopilot)
        noise = np.array([v.faults.position_noise for v in cfg.vehicles])
        self.reporter = Reporter(self.fleet, self.state, cfg.origin, noise, self.rng)
        self.delays = DelayQueue()
        self.alive = np.ones(n, bool)
        self.foreign = np.zeros(n, np.int64)
        self.seq = np.zeros((n, 2), np.int64)
        self.encoder = mav.MAVLink(None, 0, 1)
        self.endpoints: list[list[Endpoint | None]] = [[None] * n, [None] * n]
        self.vehicles = [Vehicle(k, v.sysid, self.flavour, self.fleet, self.state, cfg.origin,
                                 self, cfg.params) for k, v in enumerate(cfg.vehicles)]
        self.selector = selectors.DefaultSelector()
        self.stopping = False
        self.control: socket.socket | None = None
        # telemetry schedule: interval[i, link, stream] in seconds (inf = off)
        m = len(STREAMS)
        self.interval = np.full((n, 2, m), np.inf)
        for k, s in enumerate(STREAMS):
            self.interval[:, 0, k] = 1.0 / s.offboard_hz if s.offboard_hz else np.inf
            self.interval[:, 1, k] = 1.0 / s.gcs_hz if s.gcs_hz else np.inf
        for row, v in enumerate(cfg.vehicles):
            for name, hz in v.rates.items():
                k = [s.name for s in STREAMS].index(name)
                self.interval[row, 0, k] = 1.0 / hz if hz > 0 else np.inf
        self.default_interval = self.interval.copy()
        self.next_due = np.where(np.isinf(self.interval), np.inf, self.start_mono)
        self.sent_by_stream = np.zeros((2, m), np.int64)
        # where the time goes (seconds of perf_counter), reported by the `status` command
        self.prof = dict.fromkeys(("idle", "receive", "physics", "autopilot", "telemetry",
                                   "send", "truth"), 0.0)
        self.stats = {"ticks": 0, "steps": 0, "skipped_steps": 0, "sim_time": 0.0}
        self.errors = 0

    # -- start-up ---------------------------------------------------------------------------
    def bind(self) -> None:
        """Bind every socket (SimError on a collision) before anything is announced."""
        try:
            for row, v in enumerate(self.cfg.vehicles):
                tlog = self.records.tlog(v.sysid) if self.cfg.tlog else None
                ep = Endpoint(v.sysid, "offboard", v.ports.local, v.ports.client, v.faults,
                              self.rng, self.delays, tlog)
                ep.row, ep.link_index = row, 0
                self.endpoints[0][row] = ep
                self.selector.register(ep.sock, selectors.EVENT_READ, ep)
                if v.ports.gcs:
                    ep = Endpoint(v.sysid, "gcs", v.ports.gcs_local, v.ports.gcs, v.faults,
                                  self.rng, self.delays, tlog)
                    ep.row, ep.link_index = row, 1
                    self.endpoints[1][row] = ep
                    self.selector.register(ep.sock, selectors.EVENT_READ, ep)
                else:
                    self.interval[row, 1, :] = np.inf
                    self.next_due[row, 1, :] = np.inf
            self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.control.bind(("127.0.0.1", self.cfg.control_port))
            except OSError as exc:
                from sim.errors import SimError

                raise SimError(f"control port 127.0.0.1:{self.cfg.control_port} is unavailable "
                               f"({exc.strerror}); pick another --control-port or 0") from None
            self.control.setblocking(False)
            self.selector.register(self.control, selectors.EVENT_READ, None)
        except BaseException:
            self.close()
            raise

    def ready_info(self) -> dict:
        vehicles = []
        for row, v in enumerate(self.cfg.vehicles):
            off, gcs = self.endpoints[0][row], self.endpoints[1][row]
            lat, lon, alt = self.cfg.origin.to_global(*v.home)
            vehicles.append({
                "sysid": v.sysid, "compid": 1,
                "url": f"udpin:127.0.0.1:{v.ports.client}",
                "mavsdk_url": f"udpin://127.0.0.1:{v.ports.client}",
                "client_port": v.ports.client,
                "vehicle_port": off.local_port,
                "gcs_url": f"udpin:127.0.0.1:{v.ports.gcs}" if gcs else None,
                "gcs_vehicle_port": gcs.local_port if gcs else None,
                "home": {"east": v.home[0], "north": v.home[1], "up": v.home[2],
                         "lat": float(lat), "lon": float(lon), "alt": float(alt)},
            })
        o = self.cfg.origin
        return {"pid": os.getpid(), "flavour": self.flavour.name,
                "origin": {"lat": o.lat, "lon": o.lon, "alt": o.alt},
                "control": f"udp:127.0.0.1:{self.control.getsockname()[1]}",
                "run_dir": str(self.run_dir), "vehicles": vehicles}

    def announce(self) -> None:
        self._telemetry(time.monotonic())  # the first heartbeats are out before the ready line
        info = self.ready_info()
        text = json.dumps(info)
        tmp = self.run_dir / "sim-ready.json.tmp"
        tmp.write_text(json.dumps(info, indent=2) + "\n")
        os.replace(tmp, self.run_dir / "sim-ready.json")
        self.out.write(f"SIM READY {text}\n")
        self.out.flush()

    # -- the loop ---------------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        dt = 1.0 / self.cfg.tick_rate
        truth_dt = 1.0 / self.cfg.truth_rate if self.cfg.truth_rate > 0 else math.inf
        next_tick = time.monotonic()
        last_step = next_tick
        next_truth = next_tick
        next_flush = next_tick + 1.0
        next_checks = next_tick
        end = next_tick + duration if duration else math.inf
        die_at = [(self.start_mono + v.faults.die_at, row)
                  for row, v in enumerate(self.cfg.vehicles) if v.faults.die_at is not None]
        prof = self.prof
        clock = time.perf_counter
        while not self.stopping:
            now = time.monotonic()
            wake = next_tick
            nd = self.delays.next_due()
            if nd is not None and nd < wake:
                wake = nd
            t0 = clock()
            if self.n >= BATCH_RECEIVE_FROM and wake > now:
                # a big fleet reads its sockets once per wake-up, not once per datagram (N
                # agents' setpoints at 20-50 Hz woke the loop thousands of times a second);
                # the physics applies setpoints at its steps anyway, as an autopilot loop does
                time.sleep(wake - now)
                ready = self.selector.select(0)
            else:
                ready = self.selector.select(max(0.0, wake - now))
            t1 = clock()
            prof["idle"] += t1 - t0
            for key, _ in ready:
                if key.data is None:
                    self._control()
                else:
                    key.data.receive(self._dispatch)
            now = time.monotonic()
            self.delays.run_due(now)
            t2 = clock()
            prof["receive"] += t2 - t1
            if now < next_tick:
                continue
            # integrate all the wall time since the last step, so that simulated time keeps up
            # with the clock on a starved machine: up to 10 steps, each at most 0.1 s (stable
            # for the 0.3 s lag); only a stall over 1 s (a stopped process) is dropped
            elapsed = now - last_step
            if elapsed > 1.0:
                self.stats["skipped_steps"] += int((elapsed - 1.0) / dt)
                elapsed = 1.0
            steps = min(10, max(1, math.ceil(elapsed / dt - 1e-9)))
            step_dt = elapsed / steps
            for _ in range(steps):
                self.fleet.step(step_dt)
            self.stats["steps"] += steps
            self.stats["sim_time"] += elapsed
            last_step = now
            next_tick += dt
            if next_tick < now:
                next_tick = now + dt
            self.stats["ticks"] += 1
            t3 = clock()
            prof["physics"] += t3 - t2
            if now >= next_checks:
                next_checks = now + 0.05
                for vehicle in self.vehicles:
                    if vehicle.alive:
                        vehicle.tick(now)
                for t, row in die_at:
                    if now >= t and self.alive[row]:
                        self.kill(row, "die_at")
            t4 = clock()
            prof["autopilot"] += t4 - t3
            self._telemetry(now)
            t5 = clock()
            prof["telemetry"] += t5 - t4
            if now >= next_truth:
                next_truth = max(next_truth + truth_dt, now)
                self._truth()
                prof["truth"] += clock() - t5
            if now >= next_flush:
                next_flush = now + 1.0
                self.records.flush()
            if now >= end:
                break

    def _truth(self) -> None:
        modes = [v.mode.name for v in self.vehicles]
        self.records.truth(self.sysids, self.fleet, modes,
                           landed_state(self.fleet, np.arange(self.n)), self.alive)

    def _telemetry(self, now: float) -> None:
        """Send what is due. Frames of one vehicle and link due on the same tick share one
        datagram (as PX4's MAVLink module bundles them): one sendto per vehicle per tick."""
        boot_ms = int((now - self.start_mono) * 1000) & 0xFFFFFFFF
        for link in (0, 1):
            due_all = (self.next_due[:, link, :] <= now) & self.alive[:, None]
            if not due_all.any():
                continue
            batches = []
            for k in np.flatnonzero(due_all.any(axis=0)):
                idx = np.flatnonzero(due_all[:, k])
                batches.append((idx, self._pack_stream(link, k, idx, boot_ms)))
                # keep the phase (catch up at most one message a tick) after a short stall, so
                # rates hold on average; after a long one start afresh instead of bursting
                nd = self.next_due[idx, link, k] + self.interval[idx, link, k]
                late = nd < now - CATCH_UP
                nd[late] = now + self.interval[idx[late], link, k]
                self.next_due[idx, link, k] = nd
            t0 = time.perf_counter()
            if len(batches) == 1:
                idx, frames = batches[0]
                self._send_rows(link, idx.tolist(), frames)
            else:
                bundles: dict[int, list[bytes]] = {}
                for idx, frames in batches:
                    for row, frame in zip(idx.tolist(), frames, strict=True):
                        bundles.setdefault(row, []).append(frame)
                self._send_rows(link, list(bundles), list(bundles.values()))
            self.prof["send"] += time.perf_counter() - t0

    def _pack_stream(self, link: int, k: int, idx: np.ndarray, boot_ms: int) -> list[bytes]:
        payload = self.reporter.build(k, idx, boot_ms)
        frames = PACKERS[k].frames(payload, self.sysids[idx], self.seq[idx, link])
        self.seq[idx, link] += 1
        self.sent_by_stream[link, k] += len(frames)
        return frames

    def _send_rows(self, link: int, rows: list[int], frames: list) -> None:
        """frames[j] (bytes, or a list of frames to bundle) goes to vehicle rows[j]."""
        eps = self.endpoints[link]
        for row, frame in zip(rows, frames, strict=True):
            ep = eps[row]
            if ep is None:
                continue
            if ep.fast:
                try:
                    ep.sendto(frame if isinstance(frame, bytes) else b"".join(frame), ep.remote)
                except OSError:
                    pass  # UDP may drop (ECONNREFUSED, full buffer): so do we
            elif isinstance(frame, bytes):
                ep.send(frame)
            else:
                for f in frame:  # faults and tlogs act per frame
                    ep.send(f)

    def _send_stream(self, link: int, k: int, idx: np.ndarray, boot_ms: int) -> None:
        """Pack and send one message for the vehicles idx at once (heartbeats, requests)."""
        self._send_rows(link, idx.tolist(), self._pack_stream(link, k, idx, boot_ms))

    # -- services the autopilots use ----------------------------------------------------------
    def send(self, ep: Endpoint, msg) -> None:
        enc = self.encoder
        enc.srcSystem = int(self.sysids[ep.row])
        enc.seq = int(self.seq[ep.row, ep.link_index]) % 256
        frame = msg.pack(enc)
        self.seq[ep.row, ep.link_index] += 1
        ep.send(frame)

    def heartbeat_now(self, row: int) -> None:
        if not self.alive[row]:
            return
        boot_ms = int((time.monotonic() - self.start_mono) * 1000) & 0xFFFFFFFF
        for link in (0, 1):
            if self.endpoints[link][row] is not None:
                self._send_stream(link, 0, np.array([row]), boot_ms)

    def statustext(self, ep: Endpoint, row: int, text: str) -> None:
        self.send(ep, mav.MAVLink_statustext_message(4, text.encode()[:50]))

    def event(self, sysid: int, event: str, detail: str) -> None:
        self.records.event(sysid, event, detail)

    def setpoint(self, sysid: int, msg, applied: bool, detail: str) -> None:
        self.records.setpoint(sysid, msg, applied, detail)

    def count_foreign(self, row: int) -> None:
        self.foreign[row] += 1

    def set_interval(self, row: int, ep: Endpoint, msgid: float, interval_us: float):
        k = BY_ID.get(int(msgid)) if math.isfinite(msgid) else None
        if k is None:
            return UNSUPPORTED, f"SET_MESSAGE_INTERVAL: message {msgid:g} is not streamed"
        link = ep.link_index
        if interval_us == 0:
            self.interval[row, link, k] = self.default_interval[row, link, k]
        elif interval_us < 0:
            self.interval[row, link, k] = np.inf
        elif math.isfinite(interval_us):
            self.interval[row, link, k] = max(interval_us * 1e-6, 1.0 / self.cfg.tick_rate)
        else:
            return DENIED, "SET_MESSAGE_INTERVAL: interval must be finite"
        self.next_due[row, link, k] = aligned_due(self.interval[row, link, k], time.time(),
                                                  time.monotonic())
        return ACCEPTED, ""

    def request_message(self, row: int, ep: Endpoint, msgid: float):
        msgid = int(msgid) if math.isfinite(msgid) else -1
        if msgid == AUTOPILOT_VERSION_ID:
            self.delays.push(0.0, self._send_version, ep)
            return ACCEPTED, ""
        k = BY_ID.get(msgid)
        if k is None:
            return UNSUPPORTED, ""
        boot_ms = int((time.monotonic() - self.start_mono) * 1000) & 0xFFFFFFFF
        self.delays.push(0.0, self._send_stream, ep.link_index, k, np.array([row]), boot_ms)
        return ACCEPTED, ""

    def _send_version(self, ep: Endpoint) -> None:
        version = (4 << 24) | (5 << 16) | (0 << 8) | 255 if self.flavour.name == "ardupilot" \
            else (1 << 24) | (15 << 16) | (0 << 8) | 255
        sysid = int(self.sysids[ep.row])
        self.send(ep, mav.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5740 + sysid,
            sysid, [0] * 18))

    # -- control channel ------------------------------------------------------------------------
    def kill(self, row: int, why: str) -> None:
        self.alive[row] = False
        self.vehicles[row].alive = False
        for link in (0, 1):
            ep = self.endpoints[link][row]
            if ep is not None:
                ep.set_alive(False)
        self.event(int(self.sysids[row]), "killed", why)

    def revive(self, row: int, why: str) -> None:
        self.alive[row] = True
        self.vehicles[row].alive = True
        for link in (0, 1):
            ep = self.endpoints[link][row]
            if ep is not None:
                ep.set_alive(True)
        self.next_due[row] = time.monotonic()
        self.event(int(self.sysids[row]), "revived", why)

    def _row(self, sysid: int) -> int | None:
        return self.row_of.get(sysid)

    def _control(self) -> None:
        while True:
            try:
                data, addr = self.control.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            except OSError:
                return
            reply = self.control_command(data.decode(errors="replace").strip())
            try:
                self.control.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                pass

    def control_command(self, line: str) -> dict:
        """`kill SYSID`, `revive SYSID`, `status`, `stats`, `stop` -> a JSON-able reply."""
        words = line.split()
        if not words:
            return {"ok": False, "error": "empty command; use kill/revive SYSID, status or stop"}
        verb = words[0].lower()
        if verb in ("kill", "revive") and len(words) == 2 and words[1].isdigit():
            row = self._row(int(words[1]))
            if row is None:
                return {"ok": False, "error": f"no vehicle with sysid {words[1]}"}
            (self.kill if verb == "kill" else self.revive)(row, "control channel")
            return {"ok": True, "sysid": int(words[1]), "alive": bool(self.alive[row])}
        if verb == "status":
            return {"ok": True, "vehicles": [
                {"sysid": v.sysid, "alive": v.alive, "armed": v.armed, "mode": v.mode.name,
                 "landed": v.landed, "setpoints_applied": v.setpoints_applied,
                 "setpoints_ignored": v.setpoints_ignored,
                 "foreign_ignored": int(self.foreign[v.i])} for v in self.vehicles]}
        if verb == "stats":
            return {"ok": True, "uptime": time.monotonic() - self.start_mono,
                    "tick_rate": self.cfg.tick_rate, **self.stats,
                    "seconds": {k: round(v, 4) for k, v in self.prof.items()},
                    "sent": {s.name: [int(self.sent_by_stream[0, k]),
                                      int(self.sent_by_stream[1, k])]
                             for k, s in enumerate(STREAMS)}}
        if verb == "stop":
            self.stopping = True
            return {"ok": True}
        return {"ok": False, "error": f"unknown command {line!r}; use kill/revive SYSID, status, "
                                      "or stop"}

    def _dispatch(self, msg, ep: Endpoint) -> None:
        if ep.link_index == 1:
            # every vehicle sends to the one GCS port, and a GCS (MAVProxy's udpin) answers to
            # whichever vehicle it heard last: the GCS links act as one network, so a message
            # for another sysid is handed to that vehicle, which answers on its own GCS link
            target = getattr(msg, "target_system", 0)
            if target and target != self.sysids[ep.row]:
                row = self.row_of.get(int(target))
                if row is not None and self.endpoints[1][row] is not None:
                    ep = self.endpoints[1][row]
        if not self.alive[ep.row]:
            return
        try:
            self.vehicles[ep.row].handle(msg, ep)
        except Exception as exc:  # one odd message must never stop N vehicles
            self.errors += 1
            self.event(int(self.sysids[ep.row]), "error",
                       f"{msg.get_type()} not handled: {type(exc).__name__}: {exc}")

    # -- shutdown -----------------------------------------------------------------------------
    def install_signals(self) -> None:
        def stop(signum, frame):
            self.stopping = True

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def close(self) -> None:
        for link in self.endpoints:
            for ep in link:
                if ep is not None:
                    ep.close()
        if self.control is not None:
            self.control.close()
        self.selector.close()
        self._truth()
        self.records.flush()
        self.records.close()
