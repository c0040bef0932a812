"""Child-process supervision: each child in its own process group, logs into the run directory.

The launcher owns one Supervisor. Every child it starts is a session leader (`start_new_session`),
so `killpg` stops the child and anything the child spawned; `stop_all` sends SIGTERM to every
group, waits (bounded), then SIGKILLs what is left and reaps everything, so no orphan survives the
run. `poll` reports children that exited since the previous call (a crash is reported once).
`Waves` schedules big groups of children a few at a time (their scheduling: swarmctl/threads.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from swarmctl.threads import PARENT_ENV, renice


@dataclass(frozen=True)
class Exit:
    """A child that ended: `code` < 0 means killed by signal -code (Popen convention)."""

    name: str
    pid: int
    code: int
    expected: bool  # True if we asked it to stop (or it was allowed to finish)

    def describe(self) -> str:
        how = f"signal {-self.code}" if self.code < 0 else f"exit code {self.code}"
        return f"{self.name} (pid {self.pid}) ended with {how}"


@dataclass
class Child:
    name: str
    args: list[str]
    log_path: Path
    popen: subprocess.Popen
    log: IO[bytes]
    started: float
    may_exit: bool = False  # set when an exit is part of the plan (the GCS after landing)
    reported: bool = False
    env: Mapping[str, str] | None = None
    nice: int = 0


@dataclass
class Supervisor:
    """Starts, watches and stops the processes of one run."""

    log_dir: Path
    children: dict[str, Child] = field(default_factory=dict)
    stopping: bool = False

    def start(self, name: str, args: Sequence[str], env: Mapping[str, str] | None = None,
              cwd: Path | None = None, nice: int = 0) -> Child:
        """Start one child in its own session (process group); `nice` > 0 lowers its CPU
        priority (threads and autogroup, see renice) right after the fork, before its imports."""
        if name in self.children:
            raise ValueError(f"a child called {name!r} already exists")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "ab", buffering=0)  # unbuffered: a crash loses nothing
        full_env = dict(os.environ)
        full_env.update(env or {})
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        # children ask the kernel for a SIGHUP when this process dies (threads.hangup_with_parent)
        full_env[PARENT_ENV] = str(os.getpid())
        popen = subprocess.Popen(
            list(args), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True, env=full_env, cwd=cwd,
        )
        if nice > 0:
            renice(popen.pid, nice, group=True)
        child = Child(name, list(args), log_path, popen, log, time.monotonic(), env=env,
                      nice=nice)
        self.children[name] = child
        return child

    def restart(self, name: str) -> Child:
        """Start an ended child again, same command and environment (its log is appended to)."""
        old = self.children[name]
        if old.popen.poll() is None:
            raise ValueError(f"{name!r} is still running")
        del self.children[name]
        return self.start(name, old.args, env=old.env, nice=old.nice)

    def pids(self) -> dict[str, int]:
        return {name: c.popen.pid for name, c in self.children.items()}

    def running(self) -> list[str]:
        return [name for name, c in self.children.items() if c.popen.poll() is None]

    def poll(self) -> list[Exit]:
        """Children that ended since the last call."""
        out = []
        for c in self.children.values():
            code = c.popen.poll()
            if code is not None and not c.reported:
                c.reported = True
                c.log.close()
                out.append(Exit(c.name, c.popen.pid, code, self.stopping or c.may_exit))
        return out

    def signal(self, name: str, sig: int = signal.SIGTERM) -> None:
        c = self.children[name]
        if c.popen.poll() is None:
            _killpg(c.popen.pid, sig)

    def wait(self, names: Sequence[str], timeout: float) -> list[str]:
        """Wait (bounded) for the named children to exit; return those still running."""
        deadline = time.monotonic() + timeout
        left = list(names)
        while left and time.monotonic() < deadline:
            left = [n for n in left if self.children[n].popen.poll() is None]
            if left:
                time.sleep(0.05)
        return left

    def stop_all(self, timeout: float = 5.0, order: Sequence[Sequence[str]] = ()) -> list[Exit]:
        """SIGTERM every group (in `order` waves first, then the rest), SIGKILL after `timeout`.

        Waves let agents stop before the bus hub and the emulator they talk to.
        """
        self.stopping = True
        waves = [list(w) for w in order] + [list(self.children)]
        done: set[str] = set()
        for wave in waves:
            wave = [n for n in wave if n in self.children and n not in done]
            for n in wave:
                self.signal(n, signal.SIGTERM)
            for n in self.wait(wave, timeout):
                self.signal(n, signal.SIGKILL)
            done.update(wave)
        for c in self.children.values():
            try:
                c.popen.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                _killpg(c.popen.pid, signal.SIGKILL)
                c.popen.wait(timeout=5.0)
            # The group may still hold grandchildren that ignored SIGTERM.
            _killpg(c.popen.pid, signal.SIGKILL)
        return self.poll()


def _killpg(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


@dataclass
class Waves:
    """Start items a few at a time: at most `size` started and not yet ready at once, so N
    interpreters importing at once (~0.25 s of CPU each) never starve the emulator and the
    ground station they all depend on. A sliding window: the next item starts as soon as one
    in the window is ready (or has had `patience` s), so a slow starter holds one place of the
    window, not a whole wave.

    Pure bookkeeping (the caller starts the processes and says who is ready): `due(now, ready)`
    returns the items to start now; `done` once every item has been handed out.
    """

    items: Sequence[int]
    size: int = 4
    patience: float = 10.0
    starting: dict[int, float] = field(default_factory=dict)  # started, not ready: item -> t
    started_at: float = float("-inf")  # the latest hand-out
    waited_out: list[int] = field(default_factory=list)  # items the window stopped waiting for
    _next: int = 0

    def __post_init__(self) -> None:
        if self.size < 1:
            raise ValueError(f"wave size must be >= 1, got {self.size}")
        self.items = list(self.items)

    @property
    def done(self) -> bool:
        return self._next >= len(self.items)

    @property
    def handed_out(self) -> int:
        return self._next

    def due(self, now: float, ready: Collection[int]) -> list[int]:
        for i, t in list(self.starting.items()):
            if i in ready or now - t >= self.patience:
                del self.starting[i]
                if i not in ready:
                    self.waited_out.append(i)
        batch = self.items[self._next:self._next + self.size - len(self.starting)]
        self._next += len(batch)
        self.starting.update((i, now) for i in batch)
        if batch:
            self.started_at = now
        return batch
