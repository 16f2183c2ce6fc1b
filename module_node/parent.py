"""Whether the launcher that started this process is still there.

Core objects: ``LAUNCHER_PID_ENV`` (the launcher puts its pid there for its
children), ``LauncherWatch`` (``gone()``), ``CHECK_EVERY`` and
``exit_on_sigterm`` (the launcher's terminate unwinds a child like an exit).

A child whose launcher died (SIGKILL, a crash) is re-parented, so its
parent pid changes. Reading the parent pid only once the child is running
misses a launcher that died during the child's start-up (the child would
take its new parent for the launcher and wait out its timeouts, up to
minutes); the pid in the environment says which parent to expect. Without
it (a process started by hand) the parent at start counts.
"""

import math
import os
import signal
import time

LAUNCHER_PID_ENV = "DGAPS_LAUNCHER_PID"
CHECK_EVERY = 1.0
"""Seconds a process waits at most between two looks at its launcher."""


class LauncherWatch:
    """The launcher this process expects as its parent."""

    def __init__(self):
        text = os.environ.get(LAUNCHER_PID_ENV, "")
        self.pid = int(text) if text.isdigit() else os.getppid()
        self._next = -math.inf

    def gone(self) -> bool:
        """Whether the launcher is gone, looked at once every CHECK_EVERY seconds: a look is a system call,
        and a busy loop asks once per message."""
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + CHECK_EVERY
        return os.getppid() != self.pid


def _exit(signum, frame):
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """SIGTERM raises SystemExit(128 + 15) in the main thread, so that every finally block runs (sessions close)."""
    signal.signal(signal.SIGTERM, _exit)
