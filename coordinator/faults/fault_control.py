"""What the coordinator asks its launcher to do to processes, and the launcher's answer.

Core objects: ``request_line`` / ``parse_request`` (coordinator
-> launcher, on the coordinator's stdout), ``ack_line`` / ``parse_ack``
(launcher -> coordinator, on its stdin) and ``FaultControl`` (the
coordinator's side: ``request`` sends one request and waits, bounded, for
its answer).

The coordinator knows when a planned fault is due (episode and step); the
launcher owns the processes. So at that moment the coordinator prints
``fault INDEX ACTION MODULE`` and waits until the launcher answers
``ok INDEX TIME`` (TIME: the launcher's wall clock, seconds, just after it
acted) or ``failed INDEX REASON``. Actions: ``kill`` (SIGKILL a module),
``stop`` (SIGSTOP), ``cont`` (SIGCONT, or a restart from the latest
checkpoint if there is no stopped process: a resumed run), ``restart``
(start a new process of a module from its latest checkpoint) and
``kill-coordinator`` (SIGKILL the coordinator; no answer comes): the
vocabulary ``protocol.constants.FAULT_ACTIONS``.
"""

import time

from coordinator.processes.pipe_lines import PipeLines
from protocol.constants import FAULT_ACTIONS


def request_line(index: int, action: str, module: int) -> str:
    if action not in FAULT_ACTIONS:
        raise ValueError(f"unknown fault action {action!r}")
    return f"fault {index} {action} {module}"


def parse_request(rest: str) -> tuple[int, str, int]:
    """(index, action, module) from the words after 'fault'; ValueError if malformed."""
    index, action, module = rest.split()
    if action not in FAULT_ACTIONS:
        raise ValueError(f"unknown fault action {action!r}")
    return int(index), action, int(module)


def ack_line(index: int, done_at: float | None, reason: str = "") -> str:
    return f"ok {index} {done_at!r}\n" if done_at is not None else f"failed {index} {reason}\n"


def parse_ack(line: str) -> tuple[int, float | None, str]:
    """(index, time or None, reason) of an answer line; ValueError if malformed."""
    word, index, rest = (line.strip().split(" ", 2) + [""])[:3]
    if word == "ok":
        return int(index), float(rest), ""
    if word == "failed":
        return int(index), None, rest
    raise ValueError(f"not an answer: {line!r}")


class FaultControl:
    """The coordinator's end: requests on `out` (a text stream), answers read from file descriptor `fd`."""

    def __init__(self, out, fd: int, timeout: float):
        self.out = out
        self.timeout = timeout
        self._lines = PipeLines(fd)

    def request(self, index: int, action: str, module: int) -> tuple[float | None, str]:
        """Ask for one action; (the launcher's time when done, '') or (None, why not)."""
        print(request_line(index, action, module), file=self.out, flush=True)
        deadline = time.monotonic() + self.timeout
        while True:
            line = self._lines.next(deadline)  # None: no answer in time, or the launcher closed our stdin
            if line is None:
                return None, f"no answer from the launcher in {self.timeout:g} s"
            try:
                got, done_at, reason = parse_ack(line.decode(errors="replace"))
            except ValueError:
                continue
            if got == index:
                return done_at, reason
