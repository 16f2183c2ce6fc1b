"""The launcher's end of the host agents of a run over several hosts.

Core objects: ``RemoteHosts`` (one zenoh session to every host agent of one
run: ``wait_ready``, ``order``, ``poll``, ``failure``, ``close``) and
``HostsError``.

``dgaps run --hosts FILE`` starts the coordinator and the coordinator host's
own modules as on one machine; the modules of every ``[[hosts]]`` entry are
started, signalled and stopped by that host's agent
(``coordinator.hosts.host_agent``) on the launcher's orders. The
launcher waits for every agent's ``HostHello`` (its modules must be the
hosts file's), answers with the module flags of the run (``HostRun``), then
sends a ``HostOrder`` per start, kill, stop, continue or restart and waits,
bounded, for its ``HostAck``. It watches the agents' liveliness tokens: an
agent that goes away before every module said Hello fails the run; after
that its modules are lost like any killed module (the coordinator sees
their tokens go) and the run goes on.

A signed run (``dgaps run --sign``): each agent (``dgaps host --sign``)
makes its own modules' keys and says their public keys (``HostKeys``)
before each ``HostHello``; once every agent has, the launcher answers each
with every sender's public key (``RunKeys``: the agents', its own
coordinator's and its own modules') and then ``HostRun``. A private key
never leaves the host it was made on. An agent that signs in a run that
does not, or the other way round, is refused by name.
"""

import time

from coordinator.hosts.hosts_file import HostsPlan
from protocol import messages as m
from protocol.envelope import Seal
from protocol.keys import Keys
from protocol.transport_zenoh import Inbound, MessageTransport, Presence, ZenohOptions

SHUTDOWN_WAIT = 5.0
"""Seconds the launcher waits at the end for the agents' tokens to go."""


class HostsError(RuntimeError):
    """The host agents cannot take part: one did not answer, or says it has other modules than the hosts file."""


class RemoteHosts:
    """Orders to, and reports from, the host agents of run ``run_id`` (as ``plan`` places the modules)."""

    def __init__(self, plan: HostsPlan, run_id: str, key: bytes, flags: list[str], order_timeout: float,
                 local_keys: dict[int, bytes] | None = None):
        """local_keys: a signed run's public keys of the senders on the launcher's host; None: not signed."""
        self.plan = plan
        self.keys = Keys(run_id)
        self.flags = flags
        self.order_timeout = order_timeout
        self.transport = MessageTransport(ZenohOptions(connect=plan.connect), self.keys.hosts_inbox,
                                          seal=Seal(run_id, key, sender=m.LAUNCHER_ID),
                                          watch=self.keys.host_tokens, token=self.keys.launcher_token)
        self.hello: dict[str, int] = {}
        """Host -> the agent's pid, for every agent that said HostHello."""
        self.signed = local_keys is not None
        self.public: dict[int, bytes] = dict(local_keys or {})
        """A signed run's public key of every sender: complete once every agent said HostKeys."""
        self._keyed: set[str] = set()
        """The hosts whose agents said HostKeys."""
        self._told = False
        """Every agent of a signed run has been told the keys and the run."""
        self.exits: dict[int, int] = {}
        """Module -> exit status of its last process that exited (as its agent reported)."""
        self.lost_hosts: dict[str, float] = {}
        """Host -> when (wall clock) its agent's token went."""
        self._acks: dict[int, m.HostAck] = {}
        self._next = 0

    def _to(self, host: str, msg: m.Message) -> None:
        self.transport.send(self.keys.host_control(host), msg)

    def _take(self, timeout: float) -> bool:
        """Handle at most one event from the agents, waiting up to timeout; False if none came."""
        event = self.transport.recv(timeout)
        if event is None:
            return False
        if isinstance(event, Presence):
            host = self.keys.host_of_token(event.key)
            if host is not None and not event.alive and host in self.hello:
                self.lost_hosts.setdefault(host, time.time())
            return True
        if not isinstance(event, Inbound):
            return True
        msg = event.message
        if isinstance(msg, m.HostHello):
            self._hello(msg)
        elif isinstance(msg, m.HostKeys):
            self._host_keys(msg)
        elif isinstance(msg, m.HostAck):
            self._acks[msg.index] = msg
        elif isinstance(msg, m.ModuleExit) and self.plan.host_of(msg.module) == msg.host:
            self.exits[msg.module] = msg.status
        return True

    def _planned(self, host: str, said: str) -> tuple[int, ...]:
        """The modules the hosts file places on host (said: what named it, for the error); HostsError if none."""
        want = next((h for h in self.plan.hosts if h.name == host), None)
        if want is None:
            raise HostsError(f"host agent {host!r} ({said}) is not in the hosts file")
        return tuple(sorted(want.modules))

    def _hello(self, msg: m.HostHello) -> None:
        want = self._planned(msg.host, f"pid {msg.pid}")
        if list(want) != msg.modules:
            raise HostsError(f"host agent {msg.host!r} has modules {msg.modules}, the hosts file "
                             f"{list(want)}: give dgaps host the same --modules")
        if self.signed and msg.host not in self._keyed:  # an agent says its keys just before its Hello
            raise HostsError(f"host agent {msg.host!r} does not sign, and this run does (dgaps run --sign): "
                             f"start dgaps host with --sign")
        self.hello[msg.host] = msg.pid
        # Answer every Hello (one may race); a signed run's only once every agent's keys are in.
        if not self.signed:
            self._to(msg.host, m.HostRun(host=msg.host, flags=self.flags))
        elif self._told:
            self._tell_signed(msg.host)
        elif len(self.hello) == len(self.plan.hosts):
            for host in self.hello:
                self._tell_signed(host)
            self._told = True

    def _tell_signed(self, host: str) -> None:
        self._to(host, m.RunKeys(host=host, keys=self.public))
        self._to(host, m.HostRun(host=host, flags=self.flags))

    def _host_keys(self, msg: m.HostKeys) -> None:
        want = self._planned(msg.host, "its HostKeys")
        if not self.signed:
            raise HostsError(f"host agent {msg.host!r} signs (dgaps host --sign), and this run does not: give "
                             f"dgaps run --sign, or leave out --sign on host {msg.host}")
        if tuple(sorted(msg.keys)) != want:
            raise HostsError(f"host agent {msg.host!r} gave keys of modules {sorted(msg.keys)}, the hosts file "
                             f"places {list(want)} there")
        known = {i: self.public[i] for i in msg.keys if i in self.public}
        if known and known != {i: msg.keys[i] for i in known}:
            raise HostsError(f"host agent {msg.host!r} gave other keys than before: a second agent of the host?")
        self.public.update(msg.keys)
        self._keyed.add(msg.host)

    def wait_ready(self, timeout: float) -> None:
        """Wait until every host agent said Hello (and was told the run); HostsError after timeout."""
        deadline = time.monotonic() + timeout
        while len(self.hello) < len(self.plan.hosts):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                missing = sorted(h.name for h in self.plan.hosts if h.name not in self.hello)
                raise HostsError(f"no host agent {', '.join(missing)} in {timeout:g} s: is dgaps host --name "
                                 f"{missing[0]} --run-id {self.keys.run_id} running there, with the run's key?")
            self._take(remaining)

    def order(self, action: str, module: int, from_checkpoint: str = "") -> tuple[float | None, str]:
        """Have module's agent do action; (its wall clock when done, '') or (None, why not)."""
        host = self.plan.host_of(module)
        if host in self.lost_hosts:
            return None, f"host {host} is gone"
        index = self._next
        self._next += 1
        self._to(host, m.HostOrder(host=host, index=index, action=action, module=module,
                                   from_checkpoint=from_checkpoint))
        deadline = time.monotonic() + self.order_timeout
        while index not in self._acks:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, f"no answer from host {host} in {self.order_timeout:g} s"
            self._take(remaining)
        ack = self._acks.pop(index)
        return (ack.done_at, "") if ack.done else (None, ack.reason)

    def poll(self) -> None:
        """Take in what the agents reported, without waiting."""
        while self._take(0.0):
            pass

    def failure(self) -> str | None:
        """What went wrong on the hosts (a module exited with a non-zero status, an agent went away), or None."""
        if self.lost_hosts:
            return f"the host agent of {next(iter(self.lost_hosts))} went away"
        for i, status in sorted(self.exits.items()):
            if status != 0:
                return f"module {i} on host {self.plan.host_of(i)} exited with status {status}"
        return None

    def close(self) -> None:
        """Tell every agent to stop (its modules with it), wait a bounded time for them to go, close."""
        try:
            for h in self.plan.hosts:
                if h.name in self.hello and h.name not in self.lost_hosts:
                    self._to(h.name, m.Shutdown(reason="the run is over"))
            deadline = time.monotonic() + SHUTDOWN_WAIT
            while set(self.hello) - set(self.lost_hosts) and time.monotonic() < deadline:
                self._take(max(0.0, deadline - time.monotonic()))
        finally:
            self.transport.close()
