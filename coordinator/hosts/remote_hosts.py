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

    def __init__(self, plan: HostsPlan, run_id: str, key: bytes, flags: list[str], order_timeout: float):
        self.plan = plan
        self.keys = Keys(run_id)
        self.flags = flags
        self.order_timeout = order_timeout
        self.transport = MessageTransport(ZenohOptions(connect=plan.connect), self.keys.hosts_inbox,
                                          seal=Seal(run_id, key, sender=m.LAUNCHER_ID),
                                          watch=self.keys.host_tokens, token=self.keys.launcher_token)
        self.hello: dict[str, int] = {}
        """Host -> the agent's pid, for every agent that said HostHello."""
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
        elif isinstance(msg, m.HostAck):
            self._acks[msg.index] = msg
        elif isinstance(msg, m.ModuleExit) and self.plan.host_of(msg.module) == msg.host:
            self.exits[msg.module] = msg.status
        return True

    def _hello(self, msg: m.HostHello) -> None:
        want = next((h for h in self.plan.hosts if h.name == msg.host), None)
        if want is None:
            raise HostsError(f"host agent {msg.host!r} (pid {msg.pid}) is not in the hosts file")
        if sorted(want.modules) != msg.modules:
            raise HostsError(f"host agent {msg.host!r} has modules {msg.modules}, the hosts file "
                             f"{sorted(want.modules)}: give dgaps host the same --modules")
        self.hello[msg.host] = msg.pid
        self._to(msg.host, m.HostRun(host=msg.host, flags=self.flags))  # answer every Hello: one may race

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
