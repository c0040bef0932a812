"""What a benchmark needs to know of its host: the CPU, a calibration, thread CPU time.

Runs on different days (or hosts of the same class) compare through ratios: each benchmark
output records the CPU model and the time of a fixed reference workload (pure Python: the kind
of work an agent tick does — struct packing, float maths, dict and list operations), so a
figure can be read as "so many reference workloads" rather than as milliseconds of an unknown
machine.

Thread CPU time comes from /proc/<pid>/task/<tid>/schedstat (ns on the CPU; Linux), else from
the task's stat utime + stime (clock ticks).
"""

from __future__ import annotations

import math
import os
import struct
import time
from pathlib import Path

REFERENCE_ROUNDS = 20_000


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ('unknown' elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _reference_once() -> float:
    pack = struct.Struct("<I11fHBBB").pack
    unpack = struct.Struct("<IiiiihhhH").unpack
    frame = struct.pack("<IiiiihhhH", 1, 473977420, 85455940, 490000, 2000, 10, -20, 5, 9000)
    acc, d = 0.0, {}
    t0 = time.process_time()
    for i in range(REFERENCE_ROUNDS):
        f = unpack(frame)
        x = math.radians(f[1] * 1e-7 - 47.0) * 6378137.0
        y = math.cos(x * 1e-9) * f[2] * 1e-7
        d[i & 63] = (x, y, f[5] * 0.01)
        acc += sum(v[2] for v in list(d.values())[:4])
        pack(i, x, y, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, acc, 3527, 1, 1, 1)
    return time.process_time() - t0


def calibration(repeats: int = 5) -> dict:
    """The host's CPU model, usable cores and the reference workload's time (ms, the best of
    ``repeats``: the least disturbed by other load)."""
    best = min(_reference_once() for _ in range(repeats))
    return {"cpu_model": cpu_model(), "cores": usable_cores(),
            "reference_ms": round(best * 1e3, 2), "reference_rounds": REFERENCE_ROUNDS}


def thread_cpu(pid: int) -> dict[int, float]:
    """CPU seconds of each thread (tid -> s) of process ``pid``; {} once it is gone."""
    out = {}
    task = Path(f"/proc/{pid}/task")
    try:
        tids = [int(t) for t in os.listdir(task)]
    except OSError:
        return out
    tick = os.sysconf("SC_CLK_TCK")
    for tid in tids:
        try:
            out[tid] = int((task / str(tid) / "schedstat").read_text().split()[0]) * 1e-9
        except (OSError, ValueError, IndexError):
            try:
                fields = (task / str(tid) / "stat").read_text().rsplit(")", 1)[1].split()
                out[tid] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, ValueError, IndexError):
                continue
    return out


def cpu_between(pid: int, a: dict[int, float], b: dict[int, float]) -> tuple[float, float]:
    """(main thread, other threads) CPU s of ``pid`` between two :func:`thread_cpu` readings
    (threads that ended in between are missing: their time is not counted)."""
    main = b.get(pid, 0.0) - a.get(pid, 0.0)
    other = sum(t - a.get(tid, 0.0) for tid, t in b.items() if tid != pid)
    return main, other


def capacity(cpu_per_tick: float, cores: int) -> float:
    """Agent-ticks per second ``cores`` can carry at ``cpu_per_tick`` CPU s a tick."""
    return cores / cpu_per_tick if cpu_per_tick > 0 and math.isfinite(cpu_per_tick) else math.nan
