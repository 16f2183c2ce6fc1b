"""Lines read from a pipe with a deadline.

Core object: ``PipeLines`` (the lines of one file descriptor; ``next(deadline)``
the next one, or None at the pipe's end or once the deadline has passed).
The launcher and the processes it talks to over pipes (the coordinator's
fault requests and answers, the fork server's answers) must never block on
a peer that stopped talking, so every read waits in ``select`` until a
deadline on the monotonic clock.
"""

import os
import select
import time


class PipeLines:
    """The lines of file descriptor fd, read as they come (bytes, without the newline)."""

    def __init__(self, fd: int):
        self.fd = fd
        self._buffer = b""

    def next(self, deadline: float) -> bytes | None:
        """The next line; None at the pipe's end or when time.monotonic() reaches deadline first."""
        while b"\n" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self.fd], [], [], remaining)[0]:
                return None
            chunk = os.read(self.fd, 4096)
            if not chunk:
                return None
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line
