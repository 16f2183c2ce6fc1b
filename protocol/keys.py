"""The zenoh key expressions of one run: who publishes where, who listens where.

Core objects: ``new_run_id`` (a random run id), ``check_run_id`` and ``Keys``
(every key of one run). Every key starts with ``dgaps/<run_id>/``, so two runs
that share a zenoh network (or a machine) never hear each other.

Layout, for run id R and module id i:

- ``dgaps/R/coord/in``: everything sent to the coordinator (Hello, Act,
  RoundDone, UpdateDone, Bye, and the counters of ``central``);
- ``dgaps/R/mod/i/ctl``: coordinator -> module i (Observe, Neighbours,
  Placement, EpisodeEnd, the coordinator's replies);
- ``dgaps/R/mod/i/j/k/x``: a module -> its neighbours i < j < k (an
  exchange message, one put for all of them; ``dgaps/R/mod/i/x`` for one);
- ``dgaps/R/mod/*/all``: coordinator -> every module (EpisodeStart,
  ObserveAll, RoundTick, Shutdown); a put on this wildcard key reaches every
  module's subscription;
- ``dgaps/R/mod/**/i/**``: what module i subscribes to (its ctl, the
  exchange keys that name it and the broadcast), one subscription so that
  messages from one sender arrive in the order sent;
- ``dgaps/R/mod/watch/x``: coordinator -> its watchers (``protocol.telemetry``:
  one message an episode, when the run was started with a watcher); a
  watcher subscribes to ``dgaps/R/mod/**/x``, this key and every exchange
  key, so that it counts the bytes each link carries with one subscription
  (no module's subscription matches it: no chunk is a module id);
- ``dgaps/R/live/coord`` and ``dgaps/R/live/mod/i``: liveliness tokens; the
  coordinator watches ``dgaps/R/live/mod/*``, every module watches the
  coordinator's token.

A run over several hosts (docs/how-to/several-hosts.md) adds, for host name H:

- ``dgaps/R/host/H/ctl``: launcher -> host agent H (HostRun, HostOrder, Shutdown, RunKeys);
- ``dgaps/R/hosts/in``: host agents -> launcher (HostHello, HostAck, ModuleExit, HostKeys);
- ``dgaps/R/live/host/H`` and ``dgaps/R/live/launcher``: liveliness tokens;
  the launcher watches ``dgaps/R/live/host/*``, every agent the launcher's.
"""

import re
import secrets
from dataclasses import dataclass

ROOT = "dgaps"
_RUN_ID = re.compile(r"[0-9a-z][0-9a-z_-]{0,63}")


def new_run_id() -> str:
    """A fresh random run id: 16 hex digits."""
    return secrets.token_hex(8)


def check_run_id(run_id: str) -> str:
    """run_id itself if it is usable in a key (lower-case letters, digits, - and _), else ValueError."""
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        raise ValueError(f"run id {run_id!r} must be 1-64 of [0-9a-z_-], starting with a letter or digit")
    return run_id


@dataclass(frozen=True, slots=True)
class Keys:
    """Every key expression of the run ``run_id``."""

    run_id: str
    """The run's random id, the second element of every key."""

    def __post_init__(self):
        check_run_id(self.run_id)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    @property
    def coordinator_inbox(self) -> str:
        return f"{self.prefix}/coord/in"

    def module_control(self, module: int) -> str:
        return f"{self.prefix}/mod/{int(module)}/ctl"

    def module_exchange(self, *modules: int) -> str:
        """The key of an exchange message to every module given (each id one chunk, ascending)."""
        return f"{self.prefix}/mod/{'/'.join(str(j) for j in sorted({int(j) for j in modules}))}/x"

    def module_subscription(self, module: int) -> str:
        return f"{self.prefix}/mod/**/{int(module)}/**"

    @property
    def watch(self) -> str:
        return f"{self.prefix}/mod/watch/x"

    @property
    def watched(self) -> str:
        """What a watcher subscribes to: the watch key and every exchange key."""
        return f"{self.prefix}/mod/**/x"

    @property
    def broadcast(self) -> str:
        return f"{self.prefix}/mod/*/all"

    @property
    def coordinator_token(self) -> str:
        return f"{self.prefix}/live/coord"

    def module_token(self, module: int) -> str:
        return f"{self.prefix}/live/mod/{int(module)}"

    @property
    def module_tokens(self) -> str:
        return f"{self.prefix}/live/mod/*"

    def module_of_token(self, key: str) -> int | None:
        """The module id of a liveliness token key of this run, or None for any other key."""
        head = f"{self.prefix}/live/mod/"
        if not key.startswith(head):
            return None
        tail = key[len(head):]
        return int(tail) if tail.isdigit() else None

    def host_control(self, host: str) -> str:
        return f"{self.prefix}/host/{host}/ctl"

    @property
    def hosts_inbox(self) -> str:
        return f"{self.prefix}/hosts/in"

    def host_token(self, host: str) -> str:
        return f"{self.prefix}/live/host/{host}"

    @property
    def host_tokens(self) -> str:
        return f"{self.prefix}/live/host/*"

    @property
    def launcher_token(self) -> str:
        return f"{self.prefix}/live/launcher"

    def host_of_token(self, key: str) -> str | None:
        """The host name of a host agent's liveliness token key of this run, or None for any other key."""
        head = f"{self.prefix}/live/host/"
        return key[len(head):] if key.startswith(head) and "/" not in key[len(head):] else None
