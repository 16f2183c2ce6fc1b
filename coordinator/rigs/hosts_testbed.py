"""A run over several hosts on one machine: what tests/test_hosts.py and ``dgaps bench hosts`` set up.

Core objects: ``HostsTestbed`` (a context manager: network namespaces
(``coordinator.rigs.netns.Testbed``), a ``dgaps router`` on each, a
run key file and a hosts file; ``launch`` starts the host agents and
``dgaps run`` for one run, ``Launched.finish`` waits for them) and
``Launched``.

Host ``a`` holds the bridge, its router, the launcher and the coordinator;
every other host its router (connected to a's, directly or, with
``latency_ms``, through a ``coordinator.rigs.delay_line`` on host a: a
link of that one-way latency) and a host agent with the modules the
placement gives it. With ``shape`` every host link is rate-limited and
lossy (``coordinator.rigs.link_shaping``). Every process is started with the same
commands a person types on real hosts (docs/how-to/several-hosts.md), through ``ip
netns exec``. The routers listen on their host's address and on loopback,
port 7447 (each namespace has ports of its own), and the processes of a
host connect to their router on 127.0.0.1.
"""

import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from coordinator.rigs.link_shaping import LinkShape
from coordinator.rigs.netns import Lines, Testbed
from protocol.key_file import write_new_key
from protocol.keys import new_run_id

ROUTER_PORT = 7447
LOCAL_ROUTER = f"tcp/127.0.0.1:{ROUTER_PORT}"
DGAPS = (sys.executable, "-m", "coordinator.cli.main")
"""The dgaps command, as this interpreter runs it (the same code in every namespace)."""
ROUTER_TIMEOUT = 60.0
"""Seconds for the routers to open and find each other."""


@dataclass
class Launched:
    """The processes of one run over the testbed's hosts."""

    run_id: str
    out: Path
    run: subprocess.Popen
    """dgaps run, on host a."""
    agents: dict[str, subprocess.Popen]
    """dgaps host, per host."""
    lines: dict[str, Lines] = field(default_factory=dict)
    """Their stdout ('run' and the host labels)."""

    def finish(self, timeout: float) -> int:
        """Wait for dgaps run and the agents to exit (bounded); dgaps run's exit status."""
        deadline = time.monotonic() + timeout
        rc = None
        for proc in (self.run, *self.agents.values()):
            try:
                status = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                status = Testbed.stop(proc)
            if proc is self.run:
                rc = status
        return rc


class HostsTestbed:
    """Namespace hosts 'a' (coordinator) and `placement`'s (host -> modules), with a router each, under tmp."""

    def __init__(self, tmp: Path, placement: dict[str, tuple[int, ...]], latency_ms: float | None = None,
                 shape: LinkShape | None = None):
        self.tmp = Path(tmp)
        self.placement = placement
        self.latency_ms = latency_ms
        """With a value: each host's router reaches a's through a delay line of this one-way latency."""
        self.net = Testbed(("a", *placement), shape=shape)
        self.key_file = self.tmp / "run.key"
        self.hosts_file = self.tmp / "hosts.toml"
        self.routers: dict[str, subprocess.Popen] = {}
        self.router_lines: dict[str, Lines] = {}

    def __enter__(self):
        try:
            self.net.__enter__()
            self._prepare()
        except BaseException:
            self.net.close()
            raise
        return self

    def __exit__(self, *exc):
        self.net.close()

    def log(self, name: str):
        return open(self.tmp / f"{name}.log", "ab")

    def _prepare(self) -> None:
        self.tmp.mkdir(parents=True, exist_ok=True)
        write_new_key(self.key_file)
        lines = ['[coordinator]', f'connect = ["{LOCAL_ROUTER}"]']
        for host, modules in self.placement.items():
            lines += ["", "[[hosts]]", f'name = "{host}"', f"modules = {list(modules)}"]
        self.hosts_file.write_text("\n".join(lines) + "\n")
        a = self.net.first
        for k, (label, h) in enumerate(self.net.hosts.items()):
            argv = [*DGAPS, "router", "--listen", f"tcp/{h.address}:{ROUTER_PORT}", "--listen", LOCAL_ROUTER]
            if label != a.label:
                argv += ["--connect", self.router_endpoint() if self.latency_ms is None else self._delay_line(k)]
            with self.log(f"router-{label}") as log:
                proc = self.net.start(label, argv, log=log)
            self.routers[label] = proc
            self.router_lines[label] = Lines(proc.stdout)
        others = len(self.net.hosts) - 1
        self.router_lines[a.label].wait_for(lambda line: line.startswith("routers ") and
                                            len(line.split()) - 1 == others, ROUTER_TIMEOUT)

    def _delay_line(self, k: int) -> str:
        """Start the delay line of the k-th host's link on host a; the endpoint that host's router connects to."""
        a = self.net.first
        port = ROUTER_PORT + k
        argv = [sys.executable, "-m", "coordinator.rigs.delay_line", "--listen", f"{a.address}:{port}",
                "--to", f"127.0.0.1:{ROUTER_PORT}", "--latency-ms", repr(self.latency_ms)]
        with self.log(f"delay-line-{k}") as log:
            proc = self.net.start(a.label, argv, log=log)
        Lines(proc.stdout).wait_for(lambda line: line == "relaying", ROUTER_TIMEOUT)
        return f"tcp/{a.address}:{port}"

    def router_endpoint(self) -> str:
        """Where the other hosts' routers connect to host a's."""
        return f"tcp/{self.net.first.address}:{ROUTER_PORT}"

    def host_command(self, host: str, run_id: str, out: Path, flags: tuple[str, ...] = ()) -> list[str]:
        """dgaps host for host (and flags), as typed on that host."""
        modules = ",".join(map(str, self.placement[host]))
        return [*DGAPS, "host", "--run-id", run_id, "--name", host, "--modules", modules,
                "--connect", LOCAL_ROUTER, "--out", str(out), "--key-file", str(self.key_file), *flags]

    def run_command(self, run_id: str, out: Path, args: list[str]) -> list[str]:
        """dgaps run with args over the hosts, as typed on host a."""
        return [*DGAPS, "run", *args, "--engine", "zenoh", "--hosts", str(self.hosts_file), "--run-id", run_id,
                "--key-file", str(self.key_file), "--out", str(out)]

    def launch(self, out: Path, args: list[str], host_flags: dict[str, tuple[str, ...]] | None = None) -> Launched:
        """Start the host agents (host_flags: more flags for some) and dgaps run (args: scenario and flags) for one
        fresh run into out."""
        run_id = new_run_id()
        agents, lines = {}, {}
        for host in self.placement:
            with self.log(f"host-{host}") as log:
                command = self.host_command(host, run_id, out, (host_flags or {}).get(host, ()))
                agents[host] = self.net.start(host, command, log=log)
            lines[host] = Lines(agents[host].stdout)
        with self.log("run") as log:
            run = self.net.start("a", self.run_command(run_id, out, args), log=log)
        lines["run"] = Lines(run.stdout)
        return Launched(run_id=run_id, out=out, run=run, agents=agents, lines=lines)
