"""The emulator learns that its launcher died: the kernel's SIGHUP (PR_SET_PDEATHSIG) when the
process named by $SWARMCTL_PARENT_PID dies, at once when it is gone already (real processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from sim.process import PARENT_ENV, hangup_with_parent, orphaned

CHILD = """
import os, signal, sys, time
from pathlib import Path
out = Path(sys.argv[1])
def hup(*_):
    out.write_text("hup")
    os._exit(0)
signal.signal(signal.SIGHUP, hup)
from sim.process import hangup_with_parent, orphaned
ok = hangup_with_parent()
Path(sys.argv[1] + ".ready").write_text(f"{ok} {orphaned()} {os.getpid()}")
time.sleep(60)
"""

PARENT = """
import os, subprocess, sys, time
env = {**os.environ, "SWARMCTL_PARENT_PID": str(os.getpid())}
subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], env=env)
time.sleep(60)
"""


def _wait(path, timeout=20.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text():
            return path.read_text()
        time.sleep(0.05)
    raise AssertionError(f"{path} never appeared")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_launchers_death_is_a_sighup(tmp_path):
    out = tmp_path / "child"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(out)],
                              start_new_session=True)
    try:
        ok, was_orphaned, pid = _wait(tmp_path / "child.ready").split()
        assert (ok, was_orphaned) == ("True", "False")
        parent.kill()
        parent.wait(10)
        assert _wait(out) == "hup"
    finally:
        try:
            os.killpg(parent.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_launcher_gone_before_the_request_is_a_sighup_at_once(tmp_path):
    out = tmp_path / "child"
    env = {**os.environ, PARENT_ENV: "999999999"}  # not our parent: it died and we were adopted
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out)], env=env, timeout=60)
    assert proc.returncode == 0 and out.read_text() == "hup"


def test_without_a_launcher_nothing_is_asked(monkeypatch):
    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert hangup_with_parent() is False and orphaned() is False
    monkeypatch.setenv(PARENT_ENV, str(os.getppid()))
    assert orphaned() is False
    monkeypatch.setenv(PARENT_ENV, "999999999")
    assert orphaned() is True
