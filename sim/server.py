"""The emulator process: one event loop for N vehicles.

A selector waits on every vehicle socket and the control socket; a fixed-rate tick integrates
the physics for all vehicles at once (numpy), runs the autopilots' periodic checks, and sends the
telemetry that is due, one vectorised batch per message type and link. Rates are kept by
next_due += interval, so they hold on average even when a tick is late.

Receiving is budgeted per socket and tick (sim/link.py): a socket that used its budget leaves the
selector until the next tick, so a flood on one vehicle's port costs that vehicle its commands
and never the other vehicles' telemetry or the physics. Every accepted frame passes one gate,
Vehicle.refuse (sim/autopilot.py: the target system, then MAVLink 2 signing), before it is acted
on; every refusal is counted (status, stats, events.csv). A vehicle with a key signs what it
sends, on both links.

Every physics tick ends with the separation monitor on ground truth (sim/separation.py): near
misses and collisions of airborne vehicles go to events.csv, the run's minimum separation and
counts to separation.json; with on_collision crash both vehicles stop answering and fall.

Stopping: SIGINT, or SIGTERM from a live launcher, stops at once (records flushed). SIGHUP (the
launcher died: sim/process.py), or SIGTERM once it is gone, keeps simulating until every
vehicle is disarmed on the ground, at most ORPHAN_LANDING s (the agents land them: they get a
SIGHUP too), then stops; events.csv says which it was and what was left.
"""

from __future__ import annotations

import collections
import json
import math
import os
import selectors
import signal
import socket
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import ACCEPTED, DENIED, UNSUPPORTED, AutopilotState, Vehicle
from sim.config import SimConfig
from sim.errors import SimError
from sim.flavours import FLAVOURS
from sim.link import DelayQueue, Endpoint, Source, kernel_drops
from sim.physics import IDLE, Fleet
from sim.process import orphaned
from sim.records import Records
from sim.separation import SeparationMonitor
from sim.signing import KeyFileError, key_from_passphrase, read_key_file, sign, signing_timestamp
from sim.telemetry import BY_ID, PACKERS, STREAMS, Reporter, landed_state

LINKS = ("offboard", "gcs")
CATCH_UP = 0.25  # s: a stream this far behind catches up; further behind, it skips
AUTOPILOT_VERSION_ID = 148
HOME_POSITION_ID = 242
# only what is true: MAVLINK2 | SET_POSITION_TARGET_GLOBAL_INT | SET_POSITION_TARGET_LOCAL_NED |
# COMMAND_INT | MISSION_INT | MISSION_FLOAT, and the parameter encoding of the flavour (PX4
# bytewise, ArduPilot C cast); no FTP, fence, rally, terrain or attitude targets
CAPABILITIES = 8192 | 256 | 128 | 8 | 4 | 1
PARAM_ENCODING = {"ardupilot": 131072 | 2, "px4": 16}
HEARTBEAT, HOME_POSITION, MISSION_CURRENT = (BY_ID[0], BY_ID[HOME_POSITION_ID], BY_ID[42])
LATE_TICK = 2.0  # a tick that integrates more than this many tick periods is counted as late
ORPHAN_LANDING = 180.0  # s: without its launcher, simulate at most this long for the landings
SETUP_SIGNING_ID = 256
EXACT_MIN_EVERY = 10  # ticks: the exact minimum separation at 10 Hz (pairs under the warning
EXACT_MIN_BELOW = 80  # distance every tick); below this many airborne vehicles, every tick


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
    def __init__(self, cfg: SimConfig, run_dir: Path, out=None,
                 state_dir: Path | None = None) -> None:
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
        self.fleet = Fleet(homes, np.array([v.yaw for v in cfg.vehicles]),
                           np.array([v.faults.wind for v in cfg.vehicles], float))
        self.state = AutopilotState(n, self.flavour.autopilot, homes)
        noise = np.array([v.faults.position_noise for v in cfg.vehicles])
        self.reporter = Reporter(self.fleet, self.state, cfg.origin, noise, self.rng)
        self.delays = DelayQueue()
        self.alive = np.ones(n, bool)
        self.foreign = np.zeros(n, np.int64)
        self.seq = np.zeros((n, 2), np.int64)
        self.encoder = mav.MAVLink(None, 0, 1)
        self.endpoints: list[list[Endpoint | None]] = [[None] * n, [None] * n]
        self.state_dir = state_dir or (Path(cfg.state_dir) if cfg.state_dir
                                       else run_dir / "sim-state")
        keys = self._signing_keys()
        self.vehicles = [Vehicle(k, v.sysid, self.flavour, self.fleet, self.state, cfg.origin,
                                 self, cfg.params, self._state_file(k, v.sysid), keys[k])
                         for k, v in enumerate(cfg.vehicles)]
        self.signed = np.array([key is not None for key in keys], bool)
        self.refused = [collections.Counter() for _ in range(n)]  # reason -> frames, per vehicle
        self.refused_new: dict[int, tuple[collections.Counter, str]] = {}  # since the last second
        sep = cfg.separation
        self.monitor = SeparationMonitor(sep.warn_distance, sep.collision_distance)
        self.crashed = np.zeros(n, bool)
        self.sep_now = math.inf  # the last physics tick's minimum separation (airborne)
        self.sep_pair: tuple[int, int] | None = None  # its pair (sysids)
        self.sep_near = 0  # pairs under the warning distance
        self.sep_dt = 0.0
        self.draining: str | None = None  # why the emulator waits for the landings
        self.drain_request: str | None = None
        self.drain_started = self.drain_deadline = math.inf
        for v in self.vehicles:
            if v.params.load_problem:
                self.records.event(v.sysid, "params", v.params.load_problem)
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
        self.prof = dict.fromkeys(("idle", "receive", "physics", "separation", "autopilot",
                                   "telemetry", "send", "truth"), 0.0)
        self.stats = {"ticks": 0, "steps": 0, "skipped_steps": 0, "late_ticks": 0,
                      "max_tick_gap": 0.0, "sim_time": 0.0}
        self.errors = 0
        self.throttled: list[Endpoint] = []
        self.last_rx = np.zeros(n, np.int64)      # datagrams read, at the last 1 s update
        self.last_drop = np.zeros(n, np.int64)    # of those dropped, at the last 1 s update

    def _signing_keys(self) -> list[bytes | None]:
        """Each vehicle's signing key from its key file (SimError naming vehicle, file, fix)."""
        keys: list[bytes | None] = []
        cache: dict[Path, bytes] = {}
        for v in self.cfg.vehicles:
            if v.signing_key is None:
                keys.append(None)
                continue
            if v.signing_key not in cache:
                try:
                    cache[v.signing_key] = read_key_file(v.signing_key)
                except KeyFileError as exc:
                    raise SimError(f"{self.cfg.source}: vehicle {v.sysid}: signing key {exc}") \
                        from None
            keys.append(cache[v.signing_key])
        return keys

    def _state_file(self, row: int, sysid: int) -> Path:
        """Where vehicle `row` keeps its parameters between runs (by sysid; the rows past 255 of
        a benchmark fleet, whose sysids repeat, by row too)."""
        name = f"{self.flavour.name}-vehicle-{sysid}" + (f"-{row + 1}" if row >= 255 else "")
        return self.state_dir / f"{name}.json"

    # -- start-up ---------------------------------------------------------------------------
    def bind(self) -> None:
        """Bind every socket (SimError on a collision) before anything is announced."""
        try:
            for row, v in enumerate(self.cfg.vehicles):
                tlog = self.records.tlog(v.sysid) if self.cfg.tlog else None
                ep = Endpoint(v.sysid, "offboard", v.ports.local, v.ports.client, v.faults,
                              self.rng, self.delays, tlog, host=v.ports.host,
                              remote_host=v.ports.client_host)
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
                "url": f"udpin:{v.ports.client_host}:{v.ports.client}",
                "mavsdk_url": f"udpin://{v.ports.client_host}:{v.ports.client}",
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
        self.dt = dt
        truth_dt = 1.0 / self.cfg.truth_rate if self.cfg.truth_rate > 0 else math.inf
        now = time.monotonic()
        self.next_tick = now
        self.last_step = now
        self.next_truth = now
        self.next_second = now + 1.0
        self.next_checks = now
        self.truth_dt = truth_dt
        end = now + duration if duration else math.inf
        self.die_at = [(self.start_mono + v.faults.die_at, row)
                       for row, v in enumerate(self.cfg.vehicles) if v.faults.die_at is not None]
        prof = self.prof
        clock = time.perf_counter
        while not self.stopping:
            if self.drain_request is not None:
                self._start_drain(self.drain_request)
            now = time.monotonic()
            wake = self.next_tick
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
            self._receive(ready, late=time.monotonic() >= self.next_tick)
            now = time.monotonic()
            self.delays.run_due(now)
            prof["receive"] += clock() - t1
            if now < self.next_tick:
                continue
            self.tick(now)
            if now >= end:
                break

    def _receive(self, ready, late: bool) -> None:
        """Read the ready sockets within their budgets; a socket that used its budget leaves
        the selector until the next tick. When a tick is due (`late`), a socket that is being
        flooded waits for the next tick unread: the tick comes first."""
        tick = self.stats["ticks"]
        for key, _ in ready:
            ep = key.data
            if ep is None:
                self._control()
            elif (late and ep.flooding and ep.tick == tick) or not ep.receive(self._dispatch,
                                                                               tick):
                self.selector.unregister(ep.sock)
                self.throttled.append(ep)

    def tick(self, now: float) -> None:
        """One scheduler tick: physics, receive budgets, autopilots, telemetry, records."""
        prof, clock = self.prof, time.perf_counter
        t0 = clock()
        self.physics_tick(now)
        self._new_receive_budgets()
        t1 = clock()
        prof["physics"] += t1 - t0 - self.sep_dt
        if now >= self.next_checks:
            self.next_checks = now + 0.05
            for vehicle in self.vehicles:
                # a vehicle whose radio is dead (kill) still flies on its autopilot; a crashed
                # one's autopilot is gone with it
                if not vehicle.crashed:
                    vehicle.tick(now)
            for t, row in self.die_at:
                if now >= t and self.alive[row]:
                    self.kill(row, "die_at")
        t2 = clock()
        prof["autopilot"] += t2 - t1
        self._telemetry(now)
        t3 = clock()
        prof["telemetry"] += t3 - t2
        if now >= self.next_truth:
            self.next_truth = max(self.next_truth + self.truth_dt, now)
            self._truth()
            prof["truth"] += clock() - t3
        if now >= self.next_second:
            self.next_second = now + 1.0
            self._every_second()

    def physics_tick(self, now: float) -> None:
        """Integrate every vehicle over the wall time since the last tick, so that simulated
        time keeps up with the clock on a starved machine: up to 10 sub-steps, each at most
        0.1 s (stable for the 0.3 s lag); only a stall over 1 s (a stopped process) is dropped
        and counted in skipped_steps. Whatever must see every step (a separation monitor, say)
        belongs here, after the integration."""
        dt = self.dt
        elapsed = now - self.last_step
        self.stats["max_tick_gap"] = max(self.stats["max_tick_gap"], elapsed)
        if elapsed > LATE_TICK * dt:
            self.stats["late_ticks"] += 1
        if elapsed > 1.0:
            self.stats["skipped_steps"] += int((elapsed - 1.0) / dt)
            elapsed = 1.0
        steps = min(10, max(1, math.ceil(elapsed / dt - 1e-9)))
        step_dt = elapsed / steps
        for _ in range(steps):
            self.fleet.step(step_dt)
        self.stats["steps"] += steps
        self.stats["sim_time"] += elapsed
        self.last_step = now
        self.next_tick += dt
        if self.next_tick < now:
            self.next_tick = now + dt
        self.stats["ticks"] += 1
        self._separation(now)

    def _separation(self, now: float) -> None:
        """The separation monitor on the airborne vehicles' true positions (rows as ids, so a
        benchmark fleet whose sysids repeat is watched too); events and crashes as it finds
        them."""
        t0 = time.perf_counter()
        f = self.fleet
        rows = np.flatnonzero(~f.landed & ~self.crashed)
        if rows.size >= 2 or self.monitor.open_pairs():
            # every pair closer than the warning distance is found every tick; the exact
            # minimum above it (a widening search: ~3x the cost at 1000 vehicles) at 10 Hz
            self.monitor.exact_min = (rows.size < EXACT_MIN_BELOW
                                      or self.stats["ticks"] % EXACT_MIN_EVERY == 0)
            sample = self.monitor.update(now - self.start_mono, f.pos[rows], ids=rows)
            if not self.monitor.exact_min and not math.isfinite(sample.min_distance):
                sample = replace(sample, min_distance=self.sep_now)  # the last exact one
            elif sample.min_pair is not None:
                self.sep_pair = (int(self.sysids[sample.min_pair[0]]),
                                 int(self.sysids[sample.min_pair[1]]))
            self.sep_now, self.sep_near = sample.min_distance, sample.near
            crash = self.cfg.separation.on_collision == "crash"
            for c in sample.contacts:
                a, b = int(self.sysids[c.a]), int(self.sysids[c.b])
                self.event(a, "collision", f"with vehicle {b}: {c.distance:.3f} m at "
                                           f"t={c.time:.2f} s")
                if crash:
                    self.crash(int(c.a), f"collision with vehicle {b}")
                    self.crash(int(c.b), f"collision with vehicle {a}")
            for e in sample.ended:
                self._encounter_event(e)
        else:
            self.sep_now, self.sep_pair, self.sep_near = math.inf, None, 0
        self.sep_dt = time.perf_counter() - t0
        self.prof["separation"] += self.sep_dt

    def _encounter_event(self, e) -> None:
        a, b = int(self.sysids[e.a]), int(self.sysids[e.b])
        span = f"from t={e.start:.2f} s" + (f" to {e.end:.2f} s" if e.end is not None
                                             else " to the end of the run")
        self.event(a, "near_miss" if e.kind == "near_miss" else "collision_end",
                   f"with vehicle {b}: closest {e.distance:.3f} m at t={e.time:.2f} s ({span})")

    def separation_summary(self) -> dict:
        """The run's separation so far (what separation.json holds)."""
        m, sep = self.monitor, self.cfg.separation
        pair = None if m.min_pair is None else [int(self.sysids[r]) for r in m.min_pair]
        return {"warn_distance": sep.warn_distance,
                "collision_distance": sep.collision_distance,
                "on_collision": sep.on_collision,
                "min_distance": m.min_distance if math.isfinite(m.min_distance) else None,
                "min_time": m.min_time, "min_pair": pair,
                "near_misses": m.near_misses, "collisions": m.collisions,
                "open_encounters": len(m.open_pairs()),
                "current_min": self.sep_now if math.isfinite(self.sep_now) else None,
                "crashed": [int(s) for s in self.sysids[self.crashed]]}

    def _write_separation(self) -> None:
        tmp = self.run_dir / "separation.json.tmp"
        try:
            tmp.write_text(json.dumps(self.separation_summary(), indent=1) + "\n")
            os.replace(tmp, self.run_dir / "separation.json")
        except OSError:
            pass  # the next second tries again

    def crash(self, row: int, why: str) -> None:
        """A collision ends the flight: the vehicle stops answering, its motors stop, it falls."""
        if self.crashed[row]:
            return
        self.crashed[row] = True
        vehicle = self.vehicles[row]
        vehicle.crashed = True
        self.kill(row, why)
        f = self.fleet
        f.armed[row] = False
        f.ctrl[row] = IDLE
        f.taking_off[row] = False
        self.event(int(self.sysids[row]), "crashed", f"{why}: motors off, falling")

    def _new_receive_budgets(self) -> None:
        """Sockets that used their budget are polled again (their budgets restart with the
        tick number, sim.link.Endpoint.receive)."""
        for ep in self.throttled:
            self.selector.register(ep.sock, selectors.EVENT_READ, ep)
        self.throttled = []

    def _every_second(self) -> None:
        """Flush the records, save changed parameters, refresh the link error counters, note
        the refusals of the last second, the separation so far, and whether a drain is done."""
        for row, (counts, first) in self.refused_new.items():
            self.event(int(self.sysids[row]), "refused",
                       ", ".join(f"{n} {why}" for why, n in counts.items()) + f" (first: {first})")
        self.refused_new = {}
        self._write_separation()
        if self.draining is not None:
            self._drain_check(time.monotonic())
        self.records.flush()
        for vehicle in self.vehicles:
            vehicle.params.save()
        rx = np.zeros(self.n, np.int64)
        dropped = np.zeros(self.n, np.int64)
        for link in self.endpoints:
            for row, ep in enumerate(link):
                if ep is not None:
                    rx[row] += ep.datagrams
                    dropped[row] += ep.malformed + ep.over_budget
        self.state.comm_errors[:] = dropped
        d_rx = np.maximum(rx - self.last_rx, 1)
        self.state.comm_drop_rate[:] = np.minimum(
            10000, (dropped - self.last_drop) * 10000 // d_rx)
        self.last_rx, self.last_drop = rx, dropped

    def _truth(self) -> None:
        modes = [v.mode.name for v in self.vehicles]
        self.records.truth(self.sysids, self.fleet, modes,
                           landed_state(self.fleet, np.arange(self.n)), self.alive)
        self.records.separation(self.sep_now, self.sep_pair if math.isfinite(self.sep_now)
                                else None, self.sep_near)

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
        signed = self.signed[idx]
        if not signed.any():
            frames = PACKERS[k].frames(payload, self.sysids[idx], self.seq[idx, link])
        else:  # the SIGNED flag is under the CRC: set it in the batch, then sign those rows
            frames = PACKERS[k].frames(payload, self.sysids[idx], self.seq[idx, link],
                                       incompat=signed)
            now = signing_timestamp(time.time())
            for j in np.flatnonzero(signed).tolist():
                sig = self.vehicles[int(idx[j])].signing
                frames[j] = sign(frames[j], sig.key, link, sig.stamp(now))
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
            elif ep.alive and not ep.faulty and ep.tlog is None:  # only extra peers
                ep.send(frame if isinstance(frame, bytes) else b"".join(frame))
            elif isinstance(frame, bytes):
                ep.send(frame)
            else:
                for f in frame:  # faults and tlogs act per frame
                    ep.send(f)

    def _send_stream(self, link: int, k: int, idx: np.ndarray, boot_ms: int) -> None:
        """Pack and send one message for the vehicles idx at once (heartbeats, requests)."""
        self._send_rows(link, idx.tolist(), self._pack_stream(link, k, idx, boot_ms))

    # -- services the autopilots use ----------------------------------------------------------
    def _pack(self, row: int, link: int, msg, v1: bool = False) -> bytes:
        enc = self.encoder
        enc.srcSystem = int(self.sysids[row])
        enc.seq = int(self.seq[row, link]) % 256
        self.seq[row, link] += 1
        sig = self.vehicles[row].signing
        if sig.key is None or v1:
            return msg.pack(enc, force_mavlink1=v1 and msg.id < 256)
        s = enc.signing
        s.secret_key, s.link_id, s.sign_outgoing = sig.key, link, True
        s.timestamp = sig.stamp(signing_timestamp(time.time()))
        try:
            return msg.pack(enc)
        finally:
            s.sign_outgoing, s.secret_key = False, None

    def reply(self, src: Source, msg) -> None:
        """A message to the client that sent src's frame only, in its MAVLink version."""
        ep = src.ep
        if ep is None or not self.alive[ep.row]:
            return
        ep.send(self._pack(ep.row, ep.link_index, msg, src.v1), to=src.addr)

    def broadcast(self, row: int, msg) -> None:
        """A message to every client of vehicle `row`, on both links."""
        if not self.alive[row]:
            return
        for link in (0, 1):
            ep = self.endpoints[link][row]
            if ep is not None:
                ep.send(self._pack(row, link, msg))

    def statustext(self, row: int, severity: int, text: str) -> None:
        self.broadcast(row, mav.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _now_stream(self, row: int, k: int) -> None:
        if not self.alive[row]:
            return
        boot_ms = int((time.monotonic() - self.start_mono) * 1000) & 0xFFFFFFFF
        for link in (0, 1):
            if self.endpoints[link][row] is not None:
                self._send_stream(link, k, np.array([row]), boot_ms)

    def heartbeat_now(self, row: int) -> None:
        self._now_stream(row, HEARTBEAT)

    def home_changed(self, row: int) -> None:
        self._now_stream(row, HOME_POSITION)

    def mission_current_now(self, row: int) -> None:
        self._now_stream(row, MISSION_CURRENT)

    def event(self, sysid: int, event: str, detail: str) -> None:
        self.records.event(sysid, event, detail)

    def setpoint(self, sysid: int, msg, applied: bool, detail: str) -> None:
        self.records.setpoint(sysid, msg, applied, detail)

    def set_interval(self, row: int, src: Source, msgid: float, interval_us: float):
        k = BY_ID.get(int(msgid)) if math.isfinite(msgid) else None
        if k is None:
            return UNSUPPORTED, f"SET_MESSAGE_INTERVAL: message {msgid:g} is not streamed"
        link = src.ep.link_index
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

    def request_message(self, row: int, src: Source, msgid: float):
        msgid = int(msgid) if math.isfinite(msgid) else -1
        if msgid == AUTOPILOT_VERSION_ID:
            self.delays.push(0.0, self._send_version, src)
            return ACCEPTED, ""
        k = BY_ID.get(msgid)
        if k is None:
            return UNSUPPORTED, ""
        boot_ms = int((time.monotonic() - self.start_mono) * 1000) & 0xFFFFFFFF
        self.delays.push(0.0, self._send_stream, src.ep.link_index, k, np.array([row]), boot_ms)
        return ACCEPTED, ""

    def _send_version(self, src: Source) -> None:
        version = (4 << 24) | (5 << 16) | (0 << 8) | 255 if self.flavour.name == "ardupilot" \
            else (1 << 24) | (15 << 16) | (0 << 8) | 255
        sysid = int(self.sysids[src.ep.row])
        self.reply(src, mav.MAVLink_autopilot_version_message(
            CAPABILITIES | PARAM_ENCODING[self.flavour.name], version, 0, 0, 0, [0] * 8, [0] * 8,
            [0] * 8, 0x1209, 0x5740 + sysid, sysid, [0] * 18))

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
        for _ in range(64):  # a flood on the control port is bounded too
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

    def rx_counters(self, row: int, drops: dict[int, int]) -> dict:
        """What vehicle `row`'s sockets received and dropped (summed over both links)."""
        out = {"datagrams": 0, "frames": 0, "malformed": 0, "over_budget": 0,
               "throttled_ticks": 0, "kernel_drops": 0}
        for link in (0, 1):
            ep = self.endpoints[link][row]
            if ep is not None:
                for key, value in ep.counters().items():
                    out[key] += value
                out["kernel_drops"] += drops.get(ep.local_port, 0)
        return out

    def _vehicle_status(self, v: Vehicle, drops: dict[int, int]) -> dict:
        return {"sysid": v.sysid, "alive": v.alive, "armed": v.armed, "mode": v.mode.name,
                "landed": v.landed, "crashed": v.crashed, "setpoints_applied": v.setpoints_applied,
                "setpoints_ignored": v.setpoints_ignored,
                "foreign_ignored": int(self.foreign[v.i]),
                "signing": v.signing.key is not None,
                "refused": dict(self.refused[v.i]),
                "gcs_failsafe": v.gcs_failsafe,
                "mission_items": len(v.missions.items),
                "mission_current": int(self.state.mission_seq[v.i]),
                "rx": self.rx_counters(v.i, drops)}

    def control_command(self, line: str) -> dict:
        """`kill SYSID`, `revive SYSID`, `status [SYSID]`, `stats`, `stop` -> a JSON-able
        reply."""
        words = line.split()
        if not words:
            return {"ok": False, "error": "empty command; use kill/revive SYSID, status or stop"}
        verb = words[0].lower()
        if verb in ("kill", "revive") and len(words) == 2 and words[1].isdigit():
            row = self._row(int(words[1]))
            if row is None:
                return {"ok": False, "error": f"no vehicle with sysid {words[1]}"}
            if self.crashed[row]:
                return {"ok": False, "error": f"vehicle {words[1]} crashed (a collision); it "
                                              "cannot be killed or revived"}
            (self.kill if verb == "kill" else self.revive)(row, "control channel")
            return {"ok": True, "sysid": int(words[1]), "alive": bool(self.alive[row])}
        if verb == "status":
            drops = kernel_drops()
            if len(words) == 2 and words[1].isdigit():
                row = self._row(int(words[1]))
                if row is None:
                    return {"ok": False, "error": f"no vehicle with sysid {words[1]}"}
                return {"ok": True, "vehicles": [self._vehicle_status(self.vehicles[row],
                                                                      drops)]}
            return {"ok": True, "vehicles": [self._vehicle_status(v, drops)
                                             for v in self.vehicles]}
        if verb == "stats":
            drops = kernel_drops()
            rx = [self.rx_counters(row, drops) for row in range(self.n)]
            stats = dict(self.stats)
            self.stats["max_tick_gap"] = 0.0  # the longest gap since the previous `stats`
            refused: collections.Counter = collections.Counter()
            for counts in self.refused:
                refused.update(counts)
            return {"ok": True, "uptime": time.monotonic() - self.start_mono,
                    "tick_rate": self.cfg.tick_rate, **stats,
                    "errors": self.errors, "delay_queue": len(self.delays),
                    "refused": dict(refused), "signed_vehicles": int(self.signed.sum()),
                    "separation": self.separation_summary(), "draining": self.draining,
                    "rx": {key: sum(r[key] for r in rx) for key in rx[0]} if rx else {},
                    "seconds": {k: round(v, 4) for k, v in self.prof.items()},
                    "sent": {s.name: [int(self.sent_by_stream[0, k]),
                                      int(self.sent_by_stream[1, k])]
                             for k, s in enumerate(STREAMS)}}
        if verb == "signing" and len(words) == 3 and words[1].isdigit():
            return self._signing_command(int(words[1]), words[2])
        if verb == "stop":
            self.stopping = True
            return {"ok": True}
        return {"ok": False, "error": f"unknown command {line!r}; use kill/revive SYSID, "
                                      "status [SYSID], stats, signing SYSID PASSPHRASE|off or "
                                      "stop"}

    def _signing_command(self, sysid: int, what: str) -> dict:
        """`signing SYSID PASSPHRASE|off`: the trusted channel's SETUP_SIGNING (the control port
        is this emulator's USB: whoever reaches it can already kill vehicles)."""
        row = self._row(sysid)
        if row is None:
            return {"ok": False, "error": f"no vehicle with sysid {sysid}"}
        if what == "off":
            key = None
        else:
            try:
                key = key_from_passphrase(what)
            except UnicodeEncodeError:
                return {"ok": False, "error": "a passphrase is printable ASCII"}
            if not 16 <= len(what) <= 200:
                return {"ok": False, "error": "a passphrase has 16-200 characters"}
        self.vehicles[row].set_signing_key(key, "control channel")
        self.signed[row] = key is not None
        return {"ok": True, "sysid": sysid, "signing": key is not None}

    def _dispatch(self, msg, src: Source) -> None:
        """A decoded frame from a vehicle's socket: its vehicle accepts or refuses it (the one
        gate, Vehicle.refuse); only an accepted frame makes its sender a peer and is acted on."""
        row = src.ep.row
        if not self.alive[row]:
            return
        vehicle = self.vehicles[row]
        reason = vehicle.refuse(msg, src)
        if reason is not None:
            self.refused[row][reason] += 1
            if reason == "foreign":  # ordinary on the shared GCS port: counted, not an event
                self.foreign[row] += 1
            else:
                note = self.refused_new.get(row)
                if note is None:
                    first = f"{msg.get_type()} from {src.addr[0]}:{src.addr[1]}"
                    note = self.refused_new[row] = (collections.Counter(), first)
                note[0][reason] += 1
            return
        src.ep.add_peer(src.addr)
        try:
            vehicle.handle(msg, src)
        except Exception as exc:  # one odd message must never stop N vehicles
            self.errors += 1
            self.event(int(self.sysids[row]), "error",
                       f"{msg.get_type()} not handled: {type(exc).__name__}: {exc}")
        if msg.get_msgId() == SETUP_SIGNING_ID:
            self.signed[row] = vehicle.signing.key is not None

    # -- shutdown -----------------------------------------------------------------------------
    def install_signals(self) -> None:
        """SIGINT stops; SIGTERM stops, unless the launcher is gone; SIGHUP (the launcher died)
        waits for the landings first (a second SIGTERM then stops at once)."""
        def stop(signum, frame):
            self.stopping = True

        def term(signum, frame):
            if self.draining is None and self.drain_request is None and orphaned():
                self.drain_request = "SIGTERM after the launcher died"
            else:
                self.stopping = True

        def hangup(signum, frame):
            if self.draining is None and self.drain_request is None:
                self.drain_request = "SIGHUP: the launcher died or hung up"

        signal.signal(signal.SIGTERM, term)
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGHUP, hangup)

    def _start_drain(self, why: str) -> None:
        now = time.monotonic()
        self.draining, self.drain_request = why, None
        self.drain_started, self.drain_deadline = now, now + ORPHAN_LANDING
        flying = self._not_down()
        self.event(0, "orphaned", f"{why}: simulating until every vehicle is disarmed on the "
                                  f"ground (at most {ORPHAN_LANDING:g} s); now "
                                  f"{len(flying)} armed or airborne")
        self._drain_check(now)

    def _not_down(self) -> list[int]:
        f = self.fleet
        return np.flatnonzero(f.armed | ~f.landed).tolist()

    def _drain_check(self, now: float) -> None:
        left = self._not_down()
        waited = now - self.drain_started
        if not left:
            self.event(0, "orphaned", f"every vehicle disarmed on the ground after "
                                      f"{waited:.1f} s; stopping")
            self.stopping = True
        elif now >= self.drain_deadline:
            f = self.fleet
            what = "; ".join(f"{int(self.sysids[r])}: {self.vehicles[r].mode.name}, armed "
                             f"{int(f.armed[r])}, {f.pos[r, 2] - f.home[r, 2]:.1f} m up"
                             for r in left[:20])
            self.event(0, "orphaned", f"{len(left)} vehicle(s) still armed or airborne after "
                                      f"{waited:.0f} s, stopping anyway: {what}")
            self.stopping = True

    def close(self) -> None:
        for link in self.endpoints:
            for ep in link:
                if ep is not None:
                    ep.close()
        if self.control is not None:
            self.control.close()
        self.selector.close()
        self._truth()
        for e in self.monitor.finish():
            self._encounter_event(e)
        self._write_separation()
        for vehicle in self.vehicles:
            vehicle.params.save()
        self.records.flush()
        self.records.close()
