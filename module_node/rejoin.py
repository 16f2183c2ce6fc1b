"""When a module that did not run for a while says Hello again: the rules, sans-IO.

Core objects: ``Rejoin`` (a module process's state between a long stop or
the loss of the coordinator's liveliness token and its next Hello) and
what ``Rejoin.due`` asks of the process: ``GIVE_UP``, ``ASK``, ``HELLO``.

A module stopped for half zenoh's lease or more (SIGSTOP, or starved) may
find that its peers closed its links; zenoh links it again in a moment. A
Hello said over a closing link can be answered over it and the catch-up
lost with it, so the module holds its Hellos until the coordinator's token
has gone and come back, or ``SETTLE`` seconds passed without it going (the
links held). While the token is gone the module asks for it every
``ASK_EVERY`` seconds, opens a new zenoh session once after
``REOPEN_AFTER`` seconds, and gives up after ``return_timeout`` seconds: a
coordinator that is really gone does not come back (docs/explanation/faults.md, "A hang
longer than the lease"). Times are the caller's ``now`` (monotonic seconds).
"""

import math

ASK_EVERY = 1.0
"""Seconds between a module's questions whether the coordinator's token is back, while it waits for it."""
REOPEN_AFTER = 3.0
"""Seconds without the coordinator's token after which a module opens a new zenoh session (once a wait)."""
SETTLE = 2.0
"""Seconds a module continued after about a lease or more waits for its links to show they lapsed (the
coordinator's token goes) before it says Hello anyway; measured: the token went within 10 ms of SIGCONT."""

GIVE_UP = "give up"
"""``due``: the token stayed gone for return_timeout seconds."""
ASK = "ask"
"""``due``: ask whether the token is back (then ``token_back``, or ``not_found``)."""
HELLO = "hello"
"""``due``: the token stayed through the stop: say Hello now."""


class Rejoin:
    """One module process's rejoin state: Hellos held after a long stop, the wait for the coordinator's token."""

    def __init__(self, stop_gap: float, return_timeout: float):
        self.stop_gap = stop_gap
        """Seconds without running that count as a stop (half the lease, at least the loop's own period)."""
        self.return_timeout = return_timeout
        """Seconds the token may stay gone before the module gives up."""
        self.gone_at: float | None = None
        """When the coordinator's token went away (None: it is there)."""
        self.held_until: float | None = None
        """Hellos wait until then for the links to show whether they lapsed (None: not held)."""
        self._next_ask = math.inf
        self._reopened = False

    @property
    def quiet(self) -> bool:
        """Whether a Hello may go out now (not held after a stop, not waiting for the token)."""
        return self.gone_at is None and self.held_until is None

    def ran(self, gap: float, now: float) -> bool:
        """The process ran again after gap seconds: True if that was a stop, and its Hellos are now held."""
        if gap <= self.stop_gap or not self.quiet:
            return False
        self.held_until = now + SETTLE
        return True

    def token_gone(self, now: float) -> bool:
        """The coordinator's token went away: True if this starts a wait (not a second word of the same)."""
        if self.gone_at is not None:
            return False
        self.gone_at, self.held_until = now, None  # from now on the Hello waits for the token, not for SETTLE
        self._next_ask, self._reopened = now + ASK_EVERY, False
        return True

    def token_back(self) -> None:
        """The token is back (seen or found): the Hello goes out, nothing is held."""
        self.gone_at = self.held_until = None

    def due(self, now: float) -> str | None:
        """What the process must do now: GIVE_UP, ASK, HELLO, or nothing (None)."""
        if self.gone_at is not None:
            if now - self.gone_at > self.return_timeout:
                return GIVE_UP
            if now >= self._next_ask:
                self._next_ask = now + ASK_EVERY
                return ASK
        elif self.held_until is not None and now >= self.held_until:
            self.held_until = None
            return HELLO
        return None

    def not_found(self, now: float) -> bool:
        """An ASK did not find the token: True if the process should open a new zenoh session now (once a wait)."""
        if self._reopened or now - self.gone_at <= REOPEN_AFTER:
            return False
        self._reopened = True
        return True

    def wait(self, now: float) -> float:
        """Seconds the process may wait for a message before its next look (math.inf: no limit of this state's)."""
        if self.gone_at is not None:
            return max(0.0, min(self.gone_at + self.return_timeout, self._next_ask) - now)
        if self.held_until is not None:
            return max(0.0, self.held_until - now)
        return math.inf
