"""The host agent: starts, watches and stops the module processes placed on one host of a run over several hosts.

Core objects: ``HostAgentConfig``, ``HostAgentCore`` (sans-IO: a message
from the launcher in, the commands to carry out and the messages to send
out), the commands ``Start``, ``Signal``, ``KeepKeys`` and ``StopAll``, ``check_module_flags``
(flags from the launcher, checked as a module process would) and ``run_host_agent``
(the adapter: a zenoh session, subprocesses, signals; what ``dgaps host`` runs).

On one machine the launcher of ``dgaps run`` owns every module process; on
several hosts it cannot see the remote ones, so each host runs an agent
(docs/how-to/several-hosts.md). The agent joins the run's zenoh network through its
host's router, declares its liveliness token (``Keys.host_token``) and says
``HostHello`` (its name and modules) until the launcher answers ``HostRun``
with the flags every module of the run gets. Then it carries out
``HostOrder``s for its own modules only, answering each with a ``HostAck``:

| action | what the agent does |
|---|---|
| start | start ``python -m module_node`` (from a checkpoint if the order says so) |
| kill | SIGKILL the module process |
| stop | SIGSTOP it (a hang) |
| cont | SIGCONT it; with no process (a resumed run) a restart from the latest checkpoint |
| restart | start a new process from the module's latest checkpoint |

It reports every module exit (``ModuleExit``), and on the launcher's
``Shutdown``, or when the launcher's token goes away, stops what still runs
(SIGCONT / terminate, a bounded wait, kill) and exits. Module processes die
with the agent (parent-death signal SIGKILL), so a killed agent leaves no
module behind: its modules' tokens go and the coordinator counts them lost,
inert blocks, as after any kill.

In a signed run (``dgaps host --sign`` beside ``dgaps run --sign``) the
agent makes a key pair for each of its modules when it starts, says their
public keys (``HostKeys``) before each ``HostHello``, and takes the run's
table of every sender's public key (``RunKeys``) before ``HostRun``; it
writes its modules' private keys and the table to
``run-<r>/identity/host-<name>/`` on its own host (``KeepKeys``) and gives
its modules ``--identity`` there, so no private key crosses the network.

The agent adds the flags it owns (run id, module, run directory, zenoh
network, checkpoint start, identity) and refuses a ``HostRun`` that sets them or that
``python -m module_node`` would not accept. Its modules and itself are zenoh
clients of the host's router (or what ``--zenoh-config`` says); the run key
comes from its key file or ``DGAPS_RUN_KEY`` and goes to the modules in
their environment.
"""

import argparse
import ctypes
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator import results
from module_node import config as module_config
from module_node.parent import LAUNCHER_PID_ENV
from protocol import messages as m
from protocol.constants import HELLO_INTERVAL, HOST_START_TIMEOUT, STOP_TIMEOUT
from protocol.envelope import RUN_KEY_ENV, Seal, parse_run_key
from protocol.errors import ProtocolError
from protocol.identity import HOSTS_DIR, IDENTITY_DIR, new_keys, public_of, write_keys
from protocol.keys import Keys
from protocol.transport_zenoh import SMALL_RUNTIME, Inbound, MessageTransport, Presence, ZenohOptions

log = logging.getLogger("dgaps.host")

OWN_FLAGS = ("--run-id", "--module", "--run-dir", "--connect", "--listen", "--zenoh-config", "--from-checkpoint",
             "--identity")
"""Module flags the agent sets itself; a HostRun that sets one is refused."""
CLIENT_CONFIG = '{ mode: "client", scouting: { multicast: { enabled: false } } }\n'
"""The zenoh config of the agent and its modules without --zenoh-config: clients of the host's router."""
PR_SET_PDEATHSIG = 1
"""prctl option: the signal a process gets when its parent dies (linux/prctl.h)."""
POLL_INTERVAL = 0.1
"""Seconds between looks at the module processes."""


# ---------------------------------------------------------------------------
# The core


@dataclass(frozen=True, slots=True)
class Start:
    """Start module ``module``'s process (order ``index``), from the checkpoint named, if any."""

    index: int
    module: int
    from_checkpoint: str
    """'' (from scratch), 'latest' or a number of episodes."""


@dataclass(frozen=True, slots=True)
class Signal:
    """Send ``signal`` to module ``module``'s process (order ``index``)."""

    index: int
    module: int
    signal: int


@dataclass(frozen=True, slots=True)
class KeepKeys:
    """A signed run: write the modules' private keys and every sender's public key (``public``) before any start."""

    public: dict[int, bytes]


@dataclass(frozen=True, slots=True)
class StopAll:
    """Stop every module process and end the agent."""

    reason: str


def check_module_flags(flags: list[str]) -> int:
    """The run index of module flags from the launcher; ValueError (why) if a module could not start with them."""
    for f in flags:
        if f.split("=", 1)[0] in OWN_FLAGS:
            raise ValueError(f"{f.split('=', 1)[0]} is the host agent's to set")

    class Parser(argparse.ArgumentParser):
        def error(self, message):
            raise ValueError(message)

    p = Parser(prog="module_node", add_help=False)
    module_config.add_arguments(p)
    return module_config.config_from_args(p.parse_args([*flags, "--run-id", "x", "--module", "0",
                                                        "--run-dir", "."])).settings.run


class HostAgentCore:
    """What the agent of host ``host``, owner of ``modules``, does about each message; no IO."""

    def __init__(self, host: str, modules: tuple[int, ...], public: dict[int, bytes] | None = None):
        """public: a signed run's public keys of this host's modules (their private keys are the adapter's)."""
        self.host = host
        self.modules = frozenset(modules)
        self.public = public
        self.table: dict[int, bytes] | None = None
        """A signed run's public key of every sender (RunKeys), once told."""
        self.flags: list[str] | None = None
        """The module flags of the run (HostRun), once told."""
        self.run = 0
        """The run index those flags give (the modules' files go to OUT/run-<run>/)."""
        self.processes: dict[int, str] = {}
        """Module -> 'running' or 'stopped', for the processes that have not exited."""

    def hellos(self, pid: int) -> list[m.Message]:
        """What the agent says until the launcher answers: its keys (a signed run), then its HostHello."""
        hello = m.HostHello(host=self.host, modules=sorted(self.modules), pid=pid)
        return [hello] if self.public is None else [m.HostKeys(host=self.host, keys=self.public), hello]

    def _ack(self, index: int, reason: str) -> m.HostAck:
        return m.HostAck(host=self.host, index=index, done=False, done_at=0.0, reason=reason)

    def handle(self, msg: m.Message) -> list:
        """Commands (Start, Signal, StopAll) and messages (refusals) for msg; ProtocolError if it is not for us."""
        if isinstance(msg, m.Shutdown):
            return [StopAll(msg.reason)]
        if not isinstance(msg, (m.HostRun, m.HostOrder, m.RunKeys)) or msg.host != self.host:
            raise ProtocolError(f"unexpected {msg.kind} for host {getattr(msg, 'host', '?')}")
        if isinstance(msg, m.RunKeys):
            return self._run_keys(msg)
        if isinstance(msg, m.HostRun):
            if self.flags is not None:
                return []
            if self.public is not None and self.table is None:
                return [StopAll("the run is not signed, and this host signs (dgaps host --sign): leave out --sign, "
                                "or give dgaps run --sign")]
            try:
                self.run = check_module_flags(msg.flags)
            except ValueError as exc:
                return [StopAll(f"the launcher's module flags are refused: {exc}")]
            self.flags = list(msg.flags)
            return [] if self.table is None else [KeepKeys(self.table)]
        i, k = msg.module, msg.index
        if self.flags is None:
            return [self._ack(k, "no HostRun yet")]
        if i not in self.modules:
            return [self._ack(k, f"module {i} is not on host {self.host}")]
        state = self.processes.get(i)
        if msg.action == "start":
            return [self._ack(k, f"module {i} runs already")] if state else [Start(k, i, msg.from_checkpoint)]
        if msg.action == "restart" or (msg.action == "cont" and state is None):
            return [self._ack(k, f"module {i} runs already")] if state else [Start(k, i, "latest")]
        if state is None:
            return [self._ack(k, f"no process of module {i}")]
        sig = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}[msg.action]
        return [Signal(k, i, sig)]

    def _run_keys(self, msg: m.RunKeys) -> list:
        if self.public is None:
            return [StopAll("the run is signed (dgaps run --sign), and this host does not sign: start dgaps host "
                            "with --sign")]
        if any(msg.keys.get(i) != k for i, k in self.public.items()):
            return [StopAll("the launcher's RunKeys give this host's modules other public keys than their own")]
        if self.table is None:
            self.table = dict(msg.keys)
        return []

    def done(self, command: Start | Signal, at: float) -> m.HostAck:
        """The answer once command is carried out (at: wall clock, seconds)."""
        if isinstance(command, Start):
            self.processes[command.module] = "running"
        elif command.signal == signal.SIGSTOP:
            self.processes[command.module] = "stopped"
        elif command.signal == signal.SIGCONT:
            self.processes[command.module] = "running"
        return m.HostAck(host=self.host, index=command.index, done=True, done_at=at, reason="")

    def failed(self, command: Start | Signal, reason: str) -> m.HostAck:
        return self._ack(command.index, reason)

    def exited(self, module: int, status: int) -> m.ModuleExit:
        self.processes.pop(module, None)
        return m.ModuleExit(host=self.host, module=module, status=max(-255, min(255, status)))


# ---------------------------------------------------------------------------
# The adapter


@dataclass(frozen=True, slots=True)
class HostAgentConfig:
    """What one host agent is told on its command line."""

    run_id: str
    """The run's id (the same on every host: dgaps run --run-id)."""
    host: str
    """This host's name, as in the hosts file."""
    modules: tuple[int, ...]
    """The modules placed on this host."""
    out: Path
    """The run's output directory (the same path as the coordinator's on a shared directory)."""
    connect: tuple[str, ...]
    """The zenoh endpoints of this host's router."""
    run_key: str
    """The run key, hex (from the key file or DGAPS_RUN_KEY; passed to the modules in their environment)."""
    zenoh_config: str | None = None
    """A zenoh JSON5 file for the agent and its modules; None: clients of the router (CLIENT_CONFIG)."""
    start_timeout: float = HOST_START_TIMEOUT
    """Give up when the launcher has not answered a HostHello in this many seconds."""
    stop_timeout: float = STOP_TIMEOUT
    """Seconds a module process gets to exit after SIGTERM before it is killed."""
    hello_interval: float = HELLO_INTERVAL
    """Seconds between HostHellos until the launcher answers."""
    python: str = sys.executable
    """The interpreter that runs the modules."""
    sign: bool = False
    """A signed run: make each module's key pair here and hand out only the public keys (dgaps host --sign)."""


_libc = ctypes.CDLL(None, use_errno=True)


def _die_with(parent: int):
    """A preexec_fn: SIGKILL this child when the agent dies (and already now if it died before)."""
    def set_death_signal():
        _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent:
            os._exit(1)
    return set_death_signal


class _Modules:
    """The module processes of this agent."""

    def __init__(self, cfg: HostAgentConfig, network: list[str]):
        self.cfg = cfg
        self.network = network
        self.procs: dict[int, subprocess.Popen] = {}
        self.private = new_keys(cfg.modules) if cfg.sign else None
        self.identity: Path | None = None
        """Where the modules' keys are (a signed run, once the launcher gave the table)."""
        # The agent is its modules' launcher: they stop by themselves if it dies (module_node.parent).
        self.env = {**SMALL_RUNTIME, **os.environ, RUN_KEY_ENV: cfg.run_key, LAUNCHER_PID_ENV: str(os.getpid())}

    def keep_keys(self, run: int, public: dict[int, bytes]) -> None:
        """Write the modules' private keys and every sender's public key into this host's run directory."""
        directory = results.run_dir(self.cfg.out, run) / IDENTITY_DIR / HOSTS_DIR.format(host=self.cfg.host)
        shutil.rmtree(directory, ignore_errors=True)  # an earlier agent's keys (a resumed run): this one's are new
        write_keys(directory, self.private, public)
        self.identity = directory

    def start(self, flags: list[str], run: int, module: int, from_checkpoint: str) -> None:
        run_dir = results.run_dir(self.cfg.out, run)
        logs = run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        argv = [self.cfg.python, "-m", "module_node", *flags, "--run-id", self.cfg.run_id, "--module", str(module),
                "--run-dir", str(run_dir), *self.network]
        if from_checkpoint:
            argv += ["--from-checkpoint", from_checkpoint]
        if self.identity is not None:
            argv += ["--identity", str(self.identity)]
        with open(logs / f"module-{module}.log", "ab") as log_file:
            # The agent's main thread starts every child: the death signal follows that thread.
            self.procs[module] = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                  stderr=log_file, env=self.env, start_new_session=True,
                                                  preexec_fn=_die_with(os.getpid()))

    def signal(self, module: int, sig: int) -> None:
        """Send sig to module's process; after SIGKILL, wait until it is gone (a restart may follow at once)."""
        proc = self.procs[module]
        proc.send_signal(sig)
        if sig == signal.SIGKILL:
            proc.wait(self.cfg.stop_timeout)

    def exits(self) -> list[tuple[int, int]]:
        """(module, status) of every process that exited since the last call."""
        out = []
        for i, proc in list(self.procs.items()):
            rc = proc.poll()
            if rc is not None:
                del self.procs[i]
                out.append((i, rc))
        return out

    def stop_all(self, timeout: float, grace: float) -> None:
        """Give every live process grace seconds to exit by itself (after a Shutdown of the coordinator it
        saves and says Bye), then SIGCONT and terminate it, wait up to timeout, kill the rest; reap all."""
        deadline = time.monotonic() + grace
        for proc in self.procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for proc in self.procs.values():
            for sig in (signal.SIGCONT, signal.SIGTERM):
                try:
                    proc.send_signal(sig)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for proc in self.procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout)


def run_host_agent(cfg: HostAgentConfig, out=sys.stdout) -> int:
    """The agent's life; its exit status (0 after the launcher's Shutdown)."""
    keys = Keys(cfg.run_id)
    key = parse_run_key(cfg.run_key)
    with tempfile.TemporaryDirectory(prefix="dgaps-host-") as tmp:
        config = cfg.zenoh_config
        if config is None:
            config = str(Path(tmp) / "client.json5")
            Path(config).write_text(CLIENT_CONFIG)
        network = ["--zenoh-config", config, *(a for e in cfg.connect for a in ("--connect", e))]
        modules = _Modules(cfg, network)
        core = HostAgentCore(cfg.host, cfg.modules, None if modules.private is None else public_of(modules.private))
        transport = MessageTransport(ZenohOptions(config_file=config, connect=cfg.connect), keys.host_control(cfg.host),
                                     seal=Seal(cfg.run_id, key, sender=m.host_agent_id(cfg.modules)),
                                     watch=keys.launcher_token, token=keys.host_token(cfg.host))
        print(f"host {cfg.host} joined run {cfg.run_id}: modules {' '.join(map(str, cfg.modules))}", file=out,
              flush=True)
        status = 1
        try:
            status = _serve(cfg, core, modules, transport, keys, out)
            return status
        finally:
            modules.stop_all(cfg.stop_timeout, grace=cfg.stop_timeout if status == 0 else 0.0)
            for i, rc in modules.exits():
                log.info("module %d exited with status %d", i, rc)
            transport.close()
            print(f"host {cfg.host} stopped (status {status})", file=out, flush=True)


def _serve(cfg: HostAgentConfig, core: HostAgentCore, modules: _Modules, transport: MessageTransport, keys: Keys,
           out) -> int:
    def send(msg: m.Message) -> None:
        transport.send(keys.hosts_inbox, msg)

    started = time.monotonic()
    next_hello = started
    launcher_seen = False
    while True:
        now = time.monotonic()
        if core.flags is None:
            if now - started > cfg.start_timeout:
                log.error("no answer from the launcher in %g s", cfg.start_timeout)
                return 1
            if now >= next_hello:
                for msg in core.hellos(os.getpid()):
                    send(msg)
                next_hello = now + cfg.hello_interval
        for i, rc in modules.exits():
            log.info("module %d exited with status %d", i, rc)
            send(core.exited(i, rc))
        event = transport.recv(POLL_INTERVAL)
        if isinstance(event, Presence):
            if event.alive:
                launcher_seen = True
            elif launcher_seen:
                log.error("the launcher went away: stopping the modules")
                return 1
            continue
        if not isinstance(event, Inbound):
            continue
        try:
            commands = core.handle(event.message)
        except ProtocolError as exc:
            log.warning("rejected a message on %s: %s", event.key, exc)
            continue
        for c in commands:
            if isinstance(c, StopAll):
                print(f"host {cfg.host}: {c.reason}", file=out, flush=True)
                return 0 if core.flags is not None else 1
            if isinstance(c, m.HostAck):
                send(c)
                continue
            if isinstance(c, KeepKeys):
                modules.keep_keys(core.run, c.public)
                continue
            try:
                if isinstance(c, Start):
                    modules.start(core.flags, core.run, c.module, c.from_checkpoint)
                else:
                    modules.signal(c.module, c.signal)
            except OSError as exc:
                send(core.failed(c, str(exc)))
                continue
            log.info("%s module %d (order %d)", "started" if isinstance(c, Start) else f"signal {c.signal} to",
                     c.module, c.index)
            send(core.done(c, time.time()))
