"""The launcher of the zenoh runtime: one coordinator process and N module processes.

Core objects: ``LaunchOptions``, ``launch_run`` (one learning run: start the
processes, follow the coordinator's progress, carry out its fault requests,
stop every child), ``Launch`` (that run as an object whose named steps
``launch_run`` drives and a test can drive one by one), ``CoordinatorSaid``
(what the coordinator's lines have said), ``LaunchResult``, ``LaunchError``, ``CoordinatorKilled``
(a planned coordinator kill happened: resume the run), ``processes_mentioning``
(what is left of a run, by its directory on command lines) and ``scenario_toml``
(a Scenario as TOML text, written to ``run-<r>/scenario.toml`` for the
coordinator).

The coordinator is started with subprocess; the modules are forked by the
run's fork server (``coordinator.processes.fork_server``: one process that
imported their code once, never opens a zenoh session, and whose forks this
launcher adopts as its own children), or started with subprocess when a
``module_command`` is given or the server cannot answer. Every child has its
own session, so that Ctrl-C reaches the launcher alone, which then stops them. Every child it
started is stopped before ``launch_run`` returns or raises: terminate, wait
up to ``stop_timeout``, kill; SIGINT and SIGTERM are held while a child is
started and registered and while the children are stopped, and a last
sweep kills any child of this process with the run id on its command line.
A watched run (``LaunchOptions.watch``) adds an observer process
(``coordinator.viz.observer``) on the coordinator's network, started once
the coordinator's session is open; the modules start once it says it is
subscribed. Children get the launcher's pid (``module_node.parent``) and stop by
themselves within a second of the launcher's death. Each child's stderr goes to
``run-<r>/logs/<name>.log``; a failure quotes the tail of the failing log.

Faults (docs/explanation/faults.md): the coordinator asks for signals and restarts
(``coordinator.faults.fault_control``) and the launcher carries them out. Once every
module has said Hello, a module process that exits is the coordinator's
business (it becomes an inert block): the launcher reports it but goes on;
before that, any failed child stops the run. The launcher draws the run's
secret key (``protocol.envelope``) and passes it to its children in their
environment. ``resume=True`` continues a run whose coordinator died: the
coordinator starts from its checkpoint and says which modules to start, each
from its checkpoint of the same episode.

Network: with neither a zenoh config file nor connect endpoints, the
coordinator listens on a free loopback port and the modules connect to it
(the embedded default). Otherwise every process gets the config file and the
connect endpoints, and they meet on that network (e.g. a router per host).
Several hosts (``LaunchOptions.hosts``, docs/how-to/several-hosts.md): the modules of
each host of the hosts file are started, signalled and stopped by that
host's agent on the launcher's orders (``coordinator.hosts.remote_hosts``,
the one zenoh session the launcher then opens); the run id and key are the
ones the agents were given.
"""

import json
import os
import queue
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from coordinator import results
from protocol import files
from coordinator.faults.fault_control import ack_line, parse_request
from coordinator.processes.fork_server import ForkedProcess, ForkServer, subreaper
from coordinator.hosts.hosts_file import HostsPlan
from coordinator.hosts.remote_hosts import HostsError, RemoteHosts
from coordinator.core.journal import EVENTS_FILE, JOURNAL_FILE, PREV_STATE_FILE, STATE_FILE
from coordinator.core.zenoh_coordinator import ACTIONS_FILE, FAULTS_FILE, TIMING_FILE
from coordinator.processes.pipe_lines import PipeLines
from coordinator.viz.observer import READY as OBSERVER_READY
from coordinator.viz.recording import Target
from module_node import checkpoint
from coordinator.physics.lattice import Lattice
from module_node.parent import LAUNCHER_PID_ENV
from module_node.config import ModuleSettings
from module_node.process import warm_caches
from protocol.constants import FLOOD_PERIOD, REPLY_TIMEOUT, ROUND_TIMEOUT, START_TIMEOUT, STOP_TIMEOUT
from protocol.envelope import RUN_KEY_ENV
from protocol.identity import IDENTITY_DIR, PUBLIC_FILE, new_keys, read_public, write_keys, write_public
from protocol.messages import CHECK_SENDS_ENV, COORDINATOR_ID
from protocol.keys import new_run_id
from protocol.transport_zenoh import SMALL_RUNTIME
from protocol.wire_count import WIRE_DIR
from scenarios.conditions import CONDITIONS
from scenarios.loader import SECTIONS, Scenario, shown_source

LOG_TAIL_LINES = 15
FORK_SERVER = "fork server"
"""The child name of the run's fork server (after every Hello its exit, like a module's, does not stop the run)."""
RUN_STATE = (JOURNAL_FILE, STATE_FILE, PREV_STATE_FILE, EVENTS_FILE, FAULTS_FILE, TIMING_FILE, ACTIONS_FILE, "metrics.csv", "theta.npy")
"""Files of a run directory that a fresh run removes (with modules/)."""


@dataclass(frozen=True, slots=True)
class LaunchOptions:
    """How the launcher starts the processes of a zenoh run."""

    zenoh_config: str | None = None
    """zenoh JSON5 config file for every process; None: the embedded default."""
    connect: tuple[str, ...] = ()
    """zenoh endpoints every process connects to (several hosts); empty: the embedded default."""
    record_actions: bool = False
    """The coordinator writes run-<r>/actions.npy."""
    checkpoint_every: int = 0
    """Modules and coordinator save their state every K episodes (0: only at the end; no resume)."""
    start_timeout: float = START_TIMEOUT
    """Seconds for the coordinator to open its session and for every module to say Hello."""
    reply_timeout: float = REPLY_TIMEOUT
    """Seconds a module may take to answer before the coordinator counts it lost (a hang is seen this late)."""
    round_timeout: float = ROUND_TIMEOUT
    """Seconds an exchange round waits for a missing report."""
    flood_period: float = FLOOD_PERIOD
    """flood-id: seconds one flooding round lasts (a flood later than that lands in the next round)."""
    stop_timeout: float = STOP_TIMEOUT
    """Seconds a child gets to exit (at the end, or after terminate) before it is killed."""
    python: str = sys.executable
    """The interpreter that runs the coordinator."""
    module_command: tuple[str, ...] | None = None
    """The command that starts a module, before its flags (default: python -m module_node)."""
    hosts: HostsPlan | None = None
    """Several hosts: where each module runs and the coordinator host's router (None: every process here)."""
    run_id: str | None = None
    """The run's id (with hosts: the one the host agents were given); None: a fresh random one."""
    run_key: str | None = None
    """The run key, hex (with hosts: the one the host agents have); None: a fresh random one."""
    watch: Target | None = None
    """Where an observer process (coordinator.viz.observer) logs the run to Rerun; None: the run is not watched."""
    check_sends: bool = False
    """Every process checks each message it sends (``protocol.messages.check_sends``): for developers."""
    sign: bool = False
    """Every process signs what it sends with a key of its own and takes only what its sender signed
    (protocol.identity: the launcher writes the keys to run-<r>/identity/; over several hosts each host agent
    makes its own modules' keys, and the launcher writes every sender's public key there)."""


@dataclass(frozen=True, slots=True)
class LaunchResult:
    """What a finished run reports."""

    run_id: str
    """The run's random id."""
    wall_s: float
    """Seconds from the first process start to the last process exit."""
    pids: tuple[int, ...]
    """Process ids of every child started: the coordinator first, then the modules (restarts last)."""
    timing: dict
    """The coordinator's timing.json (with "rejected": counters per process)."""
    faults: dict = field(default_factory=dict)
    """The coordinator's faults.json (the plan, the events), plus "restarts" and "module_exits" seen here."""


class LaunchError(RuntimeError):
    """A run over zenoh failed; the message names the process and quotes its log."""

    def __init__(self, message: str, pids: Sequence[int] = ()):
        super().__init__(message)
        self.pids = tuple(pids)


class CoordinatorKilled(LaunchError):
    """The coordinator was killed as the run's fault plan said: continue with resume=True."""

    def __init__(self, message: str, pids: Sequence[int], seen_ms: float):
        super().__init__(message, pids)
        self.seen_ms = seen_ms
        """Milliseconds from the SIGKILL until the launcher saw the coordinator gone."""


# ---------------------------------------------------------------------------
# The scenario, as the coordinator reads it


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def scenario_toml(scenario: Scenario) -> str:
    """TOML text that loads back to the same scenario (tables of tables as [[section.key]])."""
    lines = [f"# written by dgaps for one run; source: {shown_source(scenario.source)}"]
    for section, values in scenario.to_dict().items():
        assert section in SECTIONS
        lines.append(f"[{section}]")
        arrays = []
        for key, value in values.items():
            if isinstance(value, list | tuple) and value and all(isinstance(x, dict) for x in value):
                arrays.append((key, value))
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, tables in arrays:
            for table in tables:
                lines.append(f"[[{section}.{key}]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# Children


@contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM until the block is done, then act on the first that came.

    A Ctrl-C raised between the fork of a child and its registration would
    leave that child running unknown to stop_all; one raised inside
    stop_all would leave the rest running. Only the main thread has signal
    handlers; elsewhere (a launcher run in a thread) nothing is held.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    before = {sig: signal.signal(sig, lambda signum, frame: came.append(signum)) for sig in held}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
        if came:
            signal.raise_signal(came[0])


class _Children:
    """The processes this launcher started (all with ``marker`` on their command line), and their stopping."""

    def __init__(self, stop_timeout: float, env: dict, marker: str):
        self.stop_timeout = stop_timeout
        self.marker = marker
        self.procs: list[tuple[str, subprocess.Popen | ForkedProcess, Path]] = []
        # The person's own zenoh runtime setting wins over ours.
        self.env = {**SMALL_RUNTIME, **os.environ, **env, LAUNCHER_PID_ENV: str(os.getpid())}
        self.stopped: set[int] = set()
        """Pids sent SIGSTOP and not continued."""
        self.server: ForkServer | None = None
        """The run's fork server, once started (None: every module through subprocess)."""

    def start(self, name: str, argv: list[str], log_path: Path, stdout=subprocess.DEVNULL,
              stdin=subprocess.DEVNULL) -> subprocess.Popen:
        assert self.marker in argv, "stop_all finds strays by the marker on their command line"
        with _signals_held(), open(log_path, "ab") as log_file:
            proc = subprocess.Popen(argv, stdin=stdin, stdout=stdout, stderr=log_file,
                                    start_new_session=True, env=self.env)
            self.procs.append((name, proc, log_path))
        return proc

    def start_server(self, argv: list[str], log_path: Path) -> None:
        self.server = ForkServer(self.start(FORK_SERVER, argv, log_path, stdout=subprocess.PIPE, stdin=subprocess.PIPE))

    def start_module(self, name: str, command: list[str], flags: list[str], log_path: Path, timeout: float):
        """A module: forked by the server if there is one that answers (shown as command + flags), else started."""
        if self.server is not None:
            with _signals_held():
                proc = self.server.fork(flags, " ".join(command + flags), log_path, timeout)
                if proc is not None:
                    self.procs.append((name, proc, log_path))
                    return proc
        return self.start(name, command + flags, log_path)

    def close_server(self) -> None:
        if self.server is not None:
            self.server.close()

    @property
    def pids(self) -> tuple[int, ...]:
        return tuple(p.pid for _, p, _ in self.procs)

    def first_failure(self, modules_too: bool) -> tuple[str, int, Path] | None:
        for name, proc, log_path in self.procs:
            # Polled whatever it is: that reaps a module the run killed, which would stay a zombie until the end
            # (a storm of 100 faults left one per kill).
            rc = proc.poll()
            if rc is not None and rc != 0 and (modules_too or not (name.startswith("module") or name == FORK_SERVER)):
                return name, rc, log_path
        return None

    def exits(self) -> dict[str, int]:
        """name -> exit status of every child that did not exit 0."""
        return {name: proc.returncode for name, proc, _ in self.procs if proc.returncode not in (None, 0)}

    def signal(self, proc: subprocess.Popen, sig: int) -> None:
        if proc.poll() is not None:
            return
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            return
        if sig == signal.SIGSTOP:
            self.stopped.add(proc.pid)
        elif sig == signal.SIGCONT:
            self.stopped.discard(proc.pid)

    def kill_stopped(self) -> None:
        """A stopped process would take no SIGTERM: kill it."""
        for _, proc, _ in self.procs:
            if proc.pid in self.stopped and proc.poll() is None:
                try:
                    proc.kill()
                except ProcessLookupError:
                    pass
        self.stopped.clear()

    def wait_all(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        for _, proc, _ in self.procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def stop_all(self) -> None:
        """Terminate every live child, wait a bounded time, kill the rest and any stray; reap all.

        Signals are held meanwhile: a second Ctrl-C must not cut the stop short."""
        with _signals_held():
            self._stop_all()
            for pid in _strays(self.marker, {p.pid for _, p, _ in self.procs}):
                try:
                    os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                except (ProcessLookupError, ChildProcessError):
                    pass

    def _stop_all(self) -> None:
        self.kill_stopped()
        for _, proc, _ in self.procs:
            if proc.poll() is None:
                try:
                    proc.terminate()
                except ProcessLookupError:
                    pass
        if not self.wait_all(self.stop_timeout):
            for _, proc, _ in self.procs:
                if proc.poll() is None:
                    try:
                        proc.kill()
                    except ProcessLookupError:
                        pass
            for _, proc, _ in self.procs:
                try:
                    proc.wait(self.stop_timeout)
                except subprocess.TimeoutExpired:
                    pass  # unkillable (D state); nothing more a launcher can do
        for _, proc, _ in self.procs:
            for stream in (proc.stdout, proc.stdin):
                if stream is not None:
                    try:
                        stream.close()
                    except OSError:
                        pass


def _processes():
    """(pid, parent pid, command line words) of every live process but this one (zombies left out)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if stat[0] != "Z":
            yield int(entry), int(stat[1]), argv


def processes_mentioning(*texts: str) -> list[int]:
    """Live pids whose command line contains every one of texts (a run's directory, its run id, ...)."""
    return [pid for pid, _, argv in _processes() if all(t in " ".join(argv) for t in texts)]


def _strays(marker: str, known: set[int]) -> list[int]:
    """Live children of this process, not in known, with the word marker on their command line.

    Words of the joined line: a forked module's title is one string (``fork_server``)."""
    return [pid for pid, parent, argv in _processes()
            if parent == os.getpid() and pid not in known and marker in " ".join(argv).split()]


def _tail(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-LOG_TAIL_LINES:]) or "(empty log)"


def _reader(stream, out: queue.SimpleQueue) -> threading.Thread:
    def run():
        for line in stream:
            out.put(line.decode(errors="replace").strip())
        out.put(None)

    t = threading.Thread(target=run, name="coordinator-stdout", daemon=True)
    t.start()
    return t


def _fresh(run_dir: Path) -> None:
    """Remove what an earlier run left in run_dir (a fresh run must not resume or restart from it)."""
    for name in RUN_STATE:
        (run_dir / name).unlink(missing_ok=True)
    for sub in (checkpoint.MODULES_DIR, "logs", WIRE_DIR, IDENTITY_DIR):
        shutil.rmtree(run_dir / sub, ignore_errors=True)


def _coordinator_argv(options: LaunchOptions, scenario_file: Path, run_id: str, condition: str, seed: int, run: int,
                      out: Path, network: list[str], resume: bool) -> list[str]:
    """The coordinator process's command line (coordinator.core.zenoh_coordinator)."""
    argv = [
        options.python, "-m", "coordinator.core.zenoh_coordinator", str(scenario_file),
        "--run-id", run_id, "--condition", condition, "--seed", str(seed), "--run", str(run),
        "--out", str(out), "--start-timeout", repr(options.start_timeout),
        "--reply-timeout", repr(options.reply_timeout), "--round-timeout", repr(options.round_timeout),
        "--flood-period", repr(options.flood_period),
        "--checkpoint-every", str(options.checkpoint_every), "--fault-control", *network,
    ]
    if options.record_actions:
        argv.append("--record-actions")
    if options.watch is not None:
        argv.append("--watch")
    if options.sign:
        argv += ["--identity", str(results.run_dir(out, run) / IDENTITY_DIR)]
    if resume:
        argv.append("--resume")
    return argv


def _observer_argv(options: LaunchOptions, scenario: Scenario, run_id: str, run_dir: Path,
                   network: list[str]) -> list[str]:
    """The observer process's command line (coordinator.viz.observer)."""
    return [options.python, "-m", "coordinator.viz.observer", "--run-id", run_id,
            "--modules", str(scenario.robot.modules), *([] if scenario.robot.ground else ["--no-ground"]),
            *network, *options.watch.for_run(run_dir).flags(),
            *(["--identity", str(run_dir / IDENTITY_DIR)] if options.sign else [])]


def _start_observer(children: _Children, argv: list[str], log_path: Path, deadline: float) -> None:
    """Start the observer and wait for its "watching" (subscribed): the modules start after, so it misses nothing."""
    proc = children.start("observer", argv, log_path, stdout=subprocess.PIPE)
    line = PipeLines(proc.stdout.fileno()).next(deadline)
    if line != OBSERVER_READY:
        raise LaunchError(f"the observer did not start watching; {log_path}:\n{_tail(log_path)}", children.pids)


def _wait_exited(children: _Children, timeout: float) -> None:
    """After the coordinator's done: every process exits (the stopped ones killed) with status 0, else LaunchError."""
    children.kill_stopped()
    children.close_server()
    if not children.wait_all(timeout):
        running = [(name, proc.pid, log) for name, proc, log in children.procs if proc.poll() is None]
        raise LaunchError("processes did not exit after the run: " + "; ".join(
            f"{name} (pid {pid}), {log}:\n{_tail(log)}" for name, pid, log in running), children.pids)
    failed = children.first_failure(modules_too=False)
    if failed is not None:
        raise LaunchError(f"{failed[0]} exited with status {failed[1]} at the end; {failed[2]}:\n"
                          f"{_tail(failed[2])}", children.pids)


def _run_faults(run_dir: Path, restarts: list[dict], children: _Children, remote: RemoteHosts | None) -> dict:
    """The coordinator's faults.json plus what only the launcher saw: restarts, module exits, hosts lost."""
    faults = json.loads((run_dir / FAULTS_FILE).read_text())
    faults["restarts"] = restarts
    faults["module_exits"] = children.exits()
    if remote is not None:
        remote.poll()
        faults["module_exits"].update({f"module {i}": rc for i, rc in remote.exits.items() if rc != 0})
        faults["hosts_lost"] = dict(remote.lost_hosts)
    return faults


@dataclass(slots=True)
class CoordinatorSaid:
    """What the coordinator has said on its stdout so far, one field per kind of line."""

    listening: list[str] = field(default_factory=list)
    """Endpoints it listens on (``listening E``): the embedded default's modules connect to the first."""
    joined: bool = False
    """Its zenoh session is open (``joined``)."""
    ready: bool = False
    """Every module said Hello (``ready``): from now on a module's exit is the coordinator's business."""
    done: bool = False
    """The run is over (``done``)."""
    eof: bool = False
    """Its stdout closed: it exited."""
    expect: list[int] | None = None
    """The modules to start (``expect I J ...``)."""
    resume: int | None = None
    """A resume's episode: the modules start from their checkpoints of it (``resume E``)."""
    episodes: int = 0
    """Episodes done (``progress K``; a resume starts from its episode)."""
    killed: float | None = None
    """When the launcher SIGKILLed the coordinator as the fault plan asked (time.monotonic())."""


class Launch:
    """One learning run over zenoh while it runs: its processes and what its coordinator says.

    ``launch_run`` drives the steps in order: ``start`` (the host agents, the
    coordinator, the fork server), ``wait_joined`` (its session is open),
    ``start_modules`` (the modules it expects), ``follow`` (its lines until it
    is done), ``finish`` (every process exited; the result), ``stop`` (always,
    last). ``handle`` takes one line of the coordinator's; ``check`` raises for
    a failed child; ``carry_out`` does one fault request.
    """

    def __init__(self, scenario: Scenario, condition: str, *, seed: int, run: int, out: Path, options: LaunchOptions,
                 progress: Callable[[int], None] | None, resume: bool):
        self.scenario, self.condition, self.seed, self.run, self.out = scenario, condition, seed, run, out
        self.options, self.progress, self.resume = options, progress, resume
        self.hosts = options.hosts
        if self.hosts is not None:
            self.hosts.check(scenario.robot.modules)
        self.run_id = options.run_id or new_run_id()
        self.run_key = options.run_key or secrets.token_hex(32)
        self.run_dir = results.run_dir(Path(out), run)
        self.logs = self.run_dir / "logs"
        self.network: list[str] = []
        if options.zenoh_config is not None:
            self.network += ["--zenoh-config", options.zenoh_config]
        for e in options.connect if self.hosts is None else self.hosts.connect:
            self.network += ["--connect", e]
        checks = {CHECK_SENDS_ENV: "1"} if options.check_sends else {}
        self.children = _Children(options.stop_timeout, {RUN_KEY_ENV: self.run_key, **checks}, self.run_id)
        self.lines: queue.SimpleQueue = queue.SimpleQueue()
        self.said = CoordinatorSaid()
        self.restarts: list[dict] = []
        self.modules: dict[int, subprocess.Popen | ForkedProcess] = {}
        self.module_cmd = list(options.module_command or (options.python, "-m", "module_node"))
        # What every module process is told, here or by a host agent (which adds its own run id, id, directory,
        # network).
        settings = ModuleSettings.of_run(scenario, condition, seed=seed, run=run, start_timeout=options.start_timeout,
                                         checkpoint_every=options.checkpoint_every)
        self.module_flags = ["--settings", settings.to_json()]
        self.remote: RemoteHosts | None = None
        self.coord: subprocess.Popen | None = None
        self.forking = options.module_command is None
        self.t0 = time.perf_counter()

    def prepare(self) -> Path:
        """The run directory made ready (a fresh run's old files removed) and the coordinator's scenario file."""
        if not self.resume:
            _fresh(self.run_dir)
        self.logs.mkdir(parents=True, exist_ok=True)
        scenario_file = self.run_dir / "scenario.toml"
        files.atomic_write_bytes(scenario_file, scenario_toml(self.scenario).encode())
        keys = self.run_dir / IDENTITY_DIR
        if self.options.sign and not (keys / PUBLIC_FILE).exists():  # a resumed run keeps its keys
            # Over several hosts, each host agent makes its own modules' keys (coordinator.hosts.remote_hosts).
            write_keys(keys, new_keys([COORDINATOR_ID, *(i for i in range(self.scenario.robot.modules)
                                                         if not self._remote(i))]))
        return scenario_file

    def _remote(self, i: int) -> bool:
        """The hosts file places module i on a host agent's host (its agent starts and signals it)."""
        return self.hosts is not None and self.hosts.host_of(i) is not None

    def start(self, scenario_file: Path) -> None:
        """The host agents ready (several hosts), then the coordinator and, beside it, the fork server."""
        options = self.options
        self.t0 = time.perf_counter()
        if self.hosts is not None:
            keys = self.run_dir / IDENTITY_DIR
            local = ({s: k for s, k in read_public(keys).items() if s == COORDINATOR_ID or not self._remote(s)}
                     if options.sign else None)
            self.remote = RemoteHosts(self.hosts, self.run_id, bytes.fromhex(self.run_key), self.module_flags,
                                      options.start_timeout, local_keys=local)
            try:
                self.remote.wait_ready(options.start_timeout)
            except HostsError as exc:
                raise LaunchError(str(exc)) from None
            if options.sign:  # every sender's public key, the host agents' modules' too, before any process reads it
                write_public(keys, self.remote.public)
        argv = _coordinator_argv(options, scenario_file, self.run_id, self.condition, self.seed, self.run, self.out,
                                 self.network, self.resume)
        self.coord = self.children.start("coordinator", argv, self.logs / "coordinator.log", stdout=subprocess.PIPE,
                                         stdin=subprocess.PIPE)
        _reader(self.coord.stdout, self.lines)
        if self.forking:
            # Started beside the coordinator: it imports while the coordinator opens its session.
            self.children.start_server([options.python, "-m", "coordinator.processes.fork_server", "--run-id",
                                        self.run_id, "--run-dir", str(self.run_dir),
                                        *(["--compiled"] if CONDITIONS[self.condition].counters_travel else [])],
                                       self.logs / "fork-server.log")

    def start_module(self, i: int, from_checkpoint: str | None, name: str) -> None:
        if self._remote(i):
            done_at, why = self.remote.order("start", i, from_checkpoint or "")
            if done_at is None:
                raise LaunchError(f"{name} did not start on host {self.hosts.host_of(i)}: {why}", self.children.pids)
            return
        connect = ["--connect", self.said.listening[0]] if not self.network else self.network
        flags = ["--run-id", self.run_id, "--module", str(i), "--run-dir", str(self.run_dir), *self.module_flags,
                 *connect, *(["--identity", str(self.run_dir / IDENTITY_DIR)] if self.options.sign else [])]
        if from_checkpoint is not None:
            flags += ["--from-checkpoint", from_checkpoint]
        self.modules[i] = self.children.start_module(name, self.module_cmd, flags, self.logs / f"module-{i}.log",
                                                     self.options.start_timeout)

    def answer(self, index: int, done_at: float | None, why: str = "") -> None:
        """The coordinator's fault request `index` done at done_at (None: not done, and why)."""
        self.coord.stdin.write(ack_line(index, done_at, why).encode())
        self.coord.stdin.flush()

    def record_restart(self, i: int, index: int, **where) -> None:
        ckpt = checkpoint.load(self.run_dir, i)
        self.restarts.append({"module": i, "fault": index, **where,
                              "episodes_done": None if ckpt is None else ckpt.episodes_done,
                              "sha256": None if ckpt is None else ckpt.sha256})

    def carry_out(self, request: str) -> None:
        """One fault request of the coordinator's (``coordinator.faults.fault_control``), done and answered."""
        index, action, i = parse_request(request)
        if action == "kill-coordinator":
            self.said.killed = time.monotonic()
            self.children.signal(self.coord, signal.SIGKILL)
            return
        if self._remote(i):
            done_at, why = self.remote.order(action, i)
            if done_at is not None and action == "restart":
                self.record_restart(i, index, host=self.hosts.host_of(i))
            self.answer(index, done_at, why)
            return
        proc = self.modules.get(i)
        if action == "restart" or (action == "cont" and (proc is None or proc.pid not in self.children.stopped)):
            self.record_restart(i, index)
            self.start_module(i, "latest", f"module {i} (restarted)")
        elif proc is None:
            self.answer(index, None, f"no process of module {i}")
            return
        else:
            self.children.signal(proc, {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}[action])
        self.answer(index, time.time())

    def handle(self, line: str | None) -> None:
        """One line of the coordinator's stdout (None: it closed)."""
        said = self.said
        if line is None:
            said.eof = True
            return
        word, _, rest = line.partition(" ")
        if word == "listening":
            said.listening.append(rest)
        elif word in ("joined", "ready", "done"):
            setattr(said, word, True)
        elif word == "expect":
            said.expect = [int(x) for x in rest.split()]
        elif word == "resume":
            said.resume = said.episodes = int(rest)
        elif word == "fault":
            try:
                self.carry_out(rest)
            except (OSError, ValueError):
                pass  # the coordinator's request times out and is recorded as not done
        elif word == "progress":
            k = int(rest)
            if self.progress is not None and k > said.episodes:
                self.progress(k - said.episodes)
            said.episodes = k

    def pump(self, timeout: float) -> None:
        """Handle the coordinator's next line, if one comes within timeout."""
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            return
        self.handle(line)

    def check(self, phase: str) -> None:
        """LaunchError naming the first child (or host) that failed, and when (phase)."""
        if self.remote is not None:
            self.remote.poll()
            why = None if self.said.ready else self.remote.failure()
            if why is not None:
                raise LaunchError(f"{why} {phase}", self.children.pids)
        failed = self.children.first_failure(modules_too=not self.said.ready)
        if failed is not None:
            name, rc, log_path = failed
            raise LaunchError(f"{name} exited with status {rc} {phase}; {log_path}:\n{_tail(log_path)}",
                              self.children.pids)

    def wait_joined(self) -> None:
        """Until the coordinator's session is open, the observer of a watched run subscribed and the fork server
        ready (start_timeout in all)."""
        deadline = time.monotonic() + self.options.start_timeout
        log = self.logs / "coordinator.log"
        while not self.said.joined:
            self.check("while opening its zenoh session")
            if self.said.eof or time.monotonic() > deadline:
                raise LaunchError(f"the coordinator did not open its session; {log}:\n{_tail(log)}", self.children.pids)
            self.pump(0.05)
        if self.options.watch is not None:
            network = self.network or ["--connect", self.said.listening[0]]
            _start_observer(self.children, _observer_argv(self.options, self.scenario, self.run_id, self.run_dir,
                                                          network), self.logs / "observer.log", deadline)
        server = self.children.server
        if server is not None and not server.wait_ready(max(0.0, deadline - time.monotonic())):
            self.check("while the fork server imported")
            log = self.logs / "fork-server.log"
            raise LaunchError(f"the fork server did not get ready; {log}:\n{_tail(log)}", self.children.pids)

    def start_modules(self) -> None:
        """Every module the coordinator expects, from its checkpoint when the run resumes."""
        start_from = None if self.said.resume is None else str(self.said.resume)
        for i in self.said.expect:
            self.start_module(i, start_from, f"module {i}")

    def follow(self) -> None:
        """The coordinator's lines until it is done; LaunchError (CoordinatorKilled) when it is gone first."""
        said, log = self.said, self.logs / "coordinator.log"
        while not said.done:
            if said.killed is not None:
                self.coord.wait(self.options.stop_timeout)
                seen_ms = (time.monotonic() - said.killed) * 1e3
                raise CoordinatorKilled(f"the coordinator was killed as planned after {said.episodes} "
                                        f"episode(s); continue the run with --resume", self.children.pids, seen_ms)
            self.check("during the run" if said.ready else "before every module said Hello")
            if said.eof and not said.done:
                rc = self.coord.wait(self.options.stop_timeout)
                raise LaunchError(f"coordinator exited with status {rc}; {log}:\n{_tail(log)}", self.children.pids)
            self.pump(0.1)

    def finish(self) -> LaunchResult:
        """Every process exited with status 0 (else LaunchError); the run's result."""
        _wait_exited(self.children, self.options.stop_timeout + self.options.reply_timeout)
        timing = json.loads((self.run_dir / TIMING_FILE).read_text())
        return LaunchResult(run_id=self.run_id, wall_s=time.perf_counter() - self.t0, pids=self.children.pids,
                            timing=timing, faults=_run_faults(self.run_dir, self.restarts, self.children, self.remote))

    def stop(self) -> None:
        """Every child stopped, the host agents' session closed: whatever happened before."""
        if self.remote is not None:
            self.remote.close()
        self.children.stop_all()


def launch_run(
    scenario: Scenario,
    condition: str,
    *,
    seed: int,
    run: int,
    out: Path,
    options: LaunchOptions = LaunchOptions(),
    progress: Callable[[int], None] | None = None,
    resume: bool = False,
) -> LaunchResult:
    """One learning run over zenoh into out/run-<run>/; progress(k) per k more episodes done.

    resume: continue the run already in out/run-<run>/ from its checkpoints (its coordinator died)."""
    warm_caches()
    _warm_physics()
    launch = Launch(scenario, condition, seed=seed, run=run, out=out, options=options, progress=progress,
                    resume=resume)
    scenario_file = launch.prepare()
    # The fork server's modules become this process's children (see coordinator.processes.fork_server).
    with subreaper() if launch.forking else nullcontext():
        try:
            launch.start(scenario_file)
            launch.wait_joined()
            launch.start_modules()
            launch.follow()
            return launch.finish()
        finally:
            launch.stop()


def _warm_physics() -> None:
    """Compile (or load) the coordinator's lattice kernels before the children start, like ``warm_caches``."""
    lattice = Lattice([(0, 0), (1, 0)])
    lattice.observe(0), lattice.is_legal(0, 1), lattice.apply(1, 1), lattice.neighbours(0)
