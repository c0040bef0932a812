"""How the emulator process learns that its launcher died.

A launcher (swarmctl's) names itself in $SWARMCTL_PARENT_PID for its children. The emulator asks
the kernel for a SIGHUP when that process dies (Linux PR_SET_PDEATHSIG), and a SIGTERM that
arrives once the launcher is gone (`orphaned`) means the same: nobody will stop the agents'
landings any more, so the emulator keeps simulating until every vehicle is down (sim/server.py).
"""

from __future__ import annotations

import os
import signal

PARENT_ENV = "SWARMCTL_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def hangup_with_parent() -> bool:
    """Ask for a SIGHUP when the process named by $SWARMCTL_PARENT_PID dies; if it is already
    gone (it died between the fork and this call, and the kernel re-parented us), SIGHUP now.
    Returns whether the request took effect (Linux only; elsewhere, or without the variable,
    False). Install the SIGHUP handler first."""
    want = os.environ.get(PARENT_ENV, "")
    if not want.isdigit():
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


def orphaned() -> bool:
    """Whether the launcher that started us ($SWARMCTL_PARENT_PID) is no longer our parent."""
    want = os.environ.get(PARENT_ENV, "")
    return want.isdigit() and os.getppid() != int(want)
