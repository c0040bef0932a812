"""What the emulator writes into the run directory: truth.csv, setpoints.csv, events.csv, tlogs.

truth.csv     one row per vehicle at a fixed rate: true state in the common ENU frame
setpoints.csv every SET_POSITION_TARGET_* received, applied or with the reason it was ignored
              (for GLOBAL_INT ones, x, y, z are latitude, longitude in degrees and altitude)
events.csv    arm/disarm, mode changes, takeoff/landing, failsafes, kills, parameter changes
separation.csv with truth.csv's rows: the minimum separation of the airborne vehicles, its pair
              and how many pairs are under the warning distance
Rows are buffered and flushed every second and on exit (SIGTERM/SIGINT).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from sim.errors import SimError

BUFFER = 1 << 24
TRUTH_HEADER = ["time_unix", "time_s", "sysid", "east", "north", "up", "v_east", "v_north", "v_up",
                "yaw_deg", "armed", "mode", "landed_state", "alive"]
SETPOINT_HEADER = ["time_unix", "time_s", "sysid", "type_mask", "frame", "x", "y", "z", "vx", "vy",
                   "vz", "yaw", "yaw_rate", "applied", "detail"]
SETPOINT_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate")
EVENT_HEADER = ["time_unix", "time_s", "sysid", "event", "detail"]
SEPARATION_HEADER = ["time_unix", "time_s", "min_distance", "sysid_a", "sysid_b", "near"]
NAMES = ("truth", "setpoints", "events", "separation")


class Records:
    def __init__(self, run_dir: Path, start_unix: float, start_mono: float) -> None:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            for stale in NAMES:
                (run_dir / f"{stale}.csv").unlink(missing_ok=True)
            # big buffers: rows reach the disk only at flush(), every second, in whole lines,
            # so a reader polling the files never sees half a row
            self._files = {name: open(run_dir / f"{name}.csv", "w", newline="", buffering=BUFFER)
                           for name in NAMES}
        except OSError as exc:
            raise SimError(f"cannot write the run directory {run_dir}: {exc.strerror}; "
                           "give a writable --run-dir") from None
        self._writers = {name: csv.writer(f) for name, f in self._files.items()}
        self._writers["truth"].writerow(TRUTH_HEADER)
        self._writers["setpoints"].writerow(SETPOINT_HEADER)
        self._writers["events"].writerow(EVENT_HEADER)
        self._writers["separation"].writerow(SEPARATION_HEADER)
        self.start_unix = start_unix
        self.start_mono = start_mono
        self.run_dir = run_dir
        self.tlogs: dict[int, object] = {}
        self._setpoints: list[tuple] = []

    def _stamp(self) -> tuple[str, str]:
        t = time.monotonic() - self.start_mono
        return f"{self.start_unix + t:.3f}", f"{t:.3f}"

    def truth(self, sysids, fleet, modes: list[str], landed_state, alive) -> None:
        unix, rel = self._stamp()
        # Python floats format far faster than numpy scalars: convert whole columns first
        cols = [np.round(fleet.pos, 3).tolist(), np.round(fleet.gvel, 3).tolist(),
                np.round(np.degrees(fleet.yaw), 1).tolist(), fleet.armed.astype(int).tolist(),
                landed_state.astype(int).tolist(), alive.astype(int).tolist(),
                [int(x) for x in sysids]]
        pos, vel, yaw, armed, landed, live, ids = cols
        f = self._files["truth"]
        f.write("".join(
            f"{unix},{rel},{ids[k]},{pos[k][0]},{pos[k][1]},{pos[k][2]},{vel[k][0]},{vel[k][1]},"
            f"{vel[k][2]},{yaw[k]},{armed[k]},{modes[k]},{landed[k]},{live[k]}\r\n"
            for k in range(len(ids))))

    def separation(self, min_distance: float, pair: tuple[int, int] | None, near: int) -> None:
        """One sample of the separation series (empty distance: fewer than two airborne)."""
        unix, rel = self._stamp()
        a, b = pair if pair is not None else ("", "")
        dist = f"{min_distance:.3f}" if min_distance != float("inf") else ""
        self._files["separation"].write(f"{unix},{rel},{dist},{a},{b},{near}\r\n")

    def setpoint(self, sysid: int, msg, applied: bool, detail: str) -> None:
        """Kept as numbers, formatted at flush(): one at a time, the formatting cost ~14 % of
        the emulator's CPU with 100 vehicles' setpoints at 20 Hz (cold caches between them)."""
        nan = float("nan")
        if hasattr(msg, "lat_int"):  # GLOBAL_INT: x, y, z hold lat, lon (deg) and alt (m)
            where = (msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt)
        else:
            where = (getattr(msg, "x", nan), getattr(msg, "y", nan), getattr(msg, "z", nan))
        self._setpoints.append((
            time.monotonic() - self.start_mono, sysid, getattr(msg, "type_mask", ""),
            getattr(msg, "coordinate_frame", ""), *where,
            *(getattr(msg, k, nan) for k in SETPOINT_FIELDS[3:]), int(applied), detail))

    def _write_setpoints(self) -> None:
        rows, self._setpoints = self._setpoints, []
        base = self.start_unix
        self._writers["setpoints"].writerows(
            (f"{base + t:.3f}", f"{t:.3f}", sysid, mask, frame,
             *(f"{v:.9g}" if k < 2 else f"{v:.4g}" for k, v in enumerate(values)),
             applied, detail)
            for t, sysid, mask, frame, *values, applied, detail in rows)

    def event(self, sysid: int, event: str, detail: str) -> None:
        unix, rel = self._stamp()
        self._writers["events"].writerow((unix, rel, sysid, event, detail))

    def tlog(self, sysid: int):
        if sysid not in self.tlogs:
            self.tlogs[sysid] = open(self.run_dir / f"vehicle-{sysid}.tlog", "wb")
        return self.tlogs[sysid]

    def flush(self) -> None:
        self._write_setpoints()
        for f in (*self._files.values(), *self.tlogs.values()):
            f.flush()

    def close(self) -> None:
        self._write_setpoints()
        for f in (*self._files.values(), *self.tlogs.values()):
            f.close()
