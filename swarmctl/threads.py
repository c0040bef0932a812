"""Linux scheduling of a process's threads: niceness (with its autogroup) and real-time
round-robin. Used by the launcher for its children and by an agent for itself."""

from __future__ import annotations

import os
import signal
from pathlib import Path


def thread_ids(pid: int) -> list[int]:
    """Thread ids of process `pid` (scheduling settings are per thread on Linux)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def renice(pid: int, nice: int, group: bool = False) -> str:
    """Put every thread of process `pid` at niceness >= `nice` and, with `group`, its
    autogroup too; returns what took effect. Best effort: lowering one's own priority needs no
    privilege, but /proc or autogroup scheduling may be missing.

    With autogroup scheduling (the Linux default on desktops and many servers) niceness ranks
    threads only inside one session's group, and every child the Supervisor starts is its own
    session: without the group's nice, N agents at nice 10 still get N full CPU shares against
    the emulator's one (docs/performance.md).
    """
    done = []
    tids = thread_ids(pid)
    try:
        for tid in tids:
            now = os.getpriority(os.PRIO_PROCESS, tid)
            if now < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        done.append(f"nice {nice} ({len(tids)} thread(s))")
    except OSError as exc:  # ProcessLookupError: a thread ended meanwhile; EPERM: not ours
        done.append(f"nice not set ({exc.strerror})")
    if group:
        path = Path(f"/proc/{pid}/autogroup")
        try:
            current = int(path.read_text().split("nice")[1])
            if current < nice:
                path.write_text(str(nice))
            done.append(f"autogroup nice {max(current, nice)}")
        except (OSError, IndexError, ValueError):
            pass  # no autogroup scheduling: thread niceness is all there is
    return ", ".join(done)


def realtime(pid: int, priority: int) -> str:
    """Put every thread of process `pid` under SCHED_RR at `priority` (1 = the lowest real-time
    level, above every ordinary thread); threads it creates later inherit it. Returns what took
    effect, for the log; never raises (a thread may end meanwhile, the OS may refuse).

    Why: many agents waking on the same tick on few cores queue behind each other's time slices
    under the ordinary scheduler (CFS), and their ticks start late; real-time threads run until
    they block, in priority order, so each agent's short tick runs at once (docs/performance.md).
    Linux caps real-time threads at 95 % of the CPU (kernel.sched_rt_runtime_us), so a runaway
    agent cannot lock the host; but more real-time work than the CPUs can do starves every
    ordinary process, which is why agents watch their own ticks
    (agent.scheduling.OverloadWatch). `priority` 0 puts the threads back under ordinary
    scheduling (their niceness is kept).
    """
    tids = thread_ids(pid)
    policy = os.SCHED_RR if priority else os.SCHED_OTHER  # 0: back to ordinary (nice kept)
    done, refused = 0, ""
    for tid in tids:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
            done += 1
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            refused = exc.strerror or str(exc)
    if refused and not done:
        return f"real-time not set ({refused})"
    if not priority:
        return f"ordinary scheduling ({done} thread(s))"
    return f"SCHED_RR priority {priority} ({done} thread(s))"


def realtime_refusal() -> str | None:
    """Why this process may not use real-time scheduling, or None if it may (probed on the
    calling thread, which is put back at once). Needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO
    of at least 3 (`ulimit -r`: the emulator runs two levels above the agents)."""
    try:
        before = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(3))
        os.sched_setscheduler(0, before, param)
        return None
    except (OSError, AttributeError) as exc:  # AttributeError: not Linux
        return getattr(exc, "strerror", None) or str(exc)


PARENT_ENV = "SWARMCTL_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def hangup_with_parent() -> bool:
    """Ask the kernel for a SIGHUP when the process named by $SWARMCTL_PARENT_PID (the
    launcher, which sets it for its children) dies; if it is already gone, SIGHUP now. Returns
    whether the request took effect (Linux only; elsewhere, or without the variable, False).

    Why the variable: the parent may die between the fork and this call, and then the kernel
    has already re-parented us; comparing getppid() with the launcher's pid catches that."""
    want = os.environ.get(PARENT_ENV)
    if not want or not want.isdigit():
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGHUP, 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != int(want):
        os.kill(os.getpid(), signal.SIGHUP)
    return True
