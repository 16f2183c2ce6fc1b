"""The launcher of the zenoh runtime: one coordinator process and N module processes.

Core objects: ``LaunchOptions``, ``launch_run`` (one learning run: start the
processes, follow the coordinator's progress, stop every child), ``LaunchResult``,
``LaunchError`` and ``scenario_toml`` (a Scenario as TOML text, written to
``run-<r>/scenario.toml`` for the coordinator).

Children are started with subprocess (never forked after zenoh is open; the
launcher itself opens no zenoh session), each in its own session so that
Ctrl-C reaches the launcher alone, which then stops them. Every child it
started is stopped before ``launch_run`` returns or raises: terminate, wait
up to ``stop_timeout``, kill. Each child's stderr goes to
``run-<r>/logs/<name>.log``; a failure quotes the tail of the failing log.

Network: with neither a zenoh config file nor connect endpoints, the
coordinator listens on a free loopback port and the modules connect to it
(the embedded default). Otherwise every process gets the config file and the
connect endpoints, and they meet on that network (e.g. a router per host).
"""

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from coordinator import results
from coordinator.zenoh_coordinator import TIMING_FILE
from protocol.keys import new_run_id
from protocol.transport_zenoh import SMALL_RUNTIME
from scenarios.loader import SECTIONS, Scenario

LOG_TAIL_LINES = 15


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
    """Modules save theta every K episodes (0: only at the end)."""
    start_timeout: float = 120.0
    """Seconds for the coordinator to open its session and for every module to say Hello."""
    reply_timeout: float = 30.0
    """Seconds the coordinator waits for any reply during the run."""
    stop_timeout: float = 5.0
    """Seconds a child gets to exit (at the end, or after terminate) before it is killed."""
    python: str = sys.executable
    """The interpreter that runs the coordinator."""
    module_command: tuple[str, ...] | None = None
    """The command that starts a module, before its flags (default: python -m module_node)."""


@dataclass(frozen=True, slots=True)
class LaunchResult:
    """What a finished run reports."""

    run_id: str
    """The run's random id."""
    wall_s: float
    """Seconds from the first process start to the last process exit."""
    pids: tuple[int, ...]
    """Process ids of every child started: the coordinator first, then the modules by id."""
    timing: dict
    """The coordinator's timing.json."""


class LaunchError(RuntimeError):
    """A run over zenoh failed; the message names the process and quotes its log."""

    def __init__(self, message: str, pids: Sequence[int] = ()):
        super().__init__(message)
        self.pids = tuple(pids)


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
    lines = [f"# written by dgaps for one run; source: {scenario.source}"]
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


class _Children:
    """The processes this launcher started, and their stopping."""

    def __init__(self, stop_timeout: float):
        self.stop_timeout = stop_timeout
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []
        # The person's own zenoh runtime setting wins over ours.
        self.env = {**SMALL_RUNTIME, **os.environ}

    def start(self, name: str, argv: list[str], log_path: Path, stdout=subprocess.DEVNULL) -> subprocess.Popen:
        with open(log_path, "wb") as log_file:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=stdout, stderr=log_file,
                                    start_new_session=True, env=self.env)
        self.procs.append((name, proc, log_path))
        return proc

    @property
    def pids(self) -> tuple[int, ...]:
        return tuple(p.pid for _, p, _ in self.procs)

    def first_failure(self) -> tuple[str, int, Path] | None:
        for name, proc, log_path in self.procs:
            rc = proc.poll()
            if rc is not None and rc != 0:
                return name, rc, log_path
        return None

    def wait_all(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        for _, proc, _ in self.procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def stop_all(self) -> None:
        """Terminate every live child, wait a bounded time, kill the rest; reap all."""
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
            if proc.stdout is not None:
                proc.stdout.close()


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


def launch_run(
    scenario: Scenario,
    condition: str,
    *,
    seed: int,
    run: int,
    out: Path,
    options: LaunchOptions = LaunchOptions(),
    progress: Callable[[int], None] | None = None,
) -> LaunchResult:
    """One learning run over zenoh into out/run-<run>/; progress(k) per k more episodes done."""
    n = scenario.robot.modules
    run_id = new_run_id()
    run_dir = results.run_dir(Path(out), run)
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    scenario_file = run_dir / "scenario.toml"
    results.atomic_write_bytes(scenario_file, scenario_toml(scenario).encode())
    network: list[str] = []
    if options.zenoh_config is not None:
        network += ["--zenoh-config", options.zenoh_config]
    for e in options.connect:
        network += ["--connect", e]
    embedded = not network
    children = _Children(options.stop_timeout)
    lines: queue.SimpleQueue = queue.SimpleQueue()
    t0 = time.perf_counter()
    try:
        coord_argv = [
            options.python, "-m", "coordinator.zenoh_coordinator", str(scenario_file),
            "--run-id", run_id, "--condition", condition, "--seed", str(seed), "--run", str(run),
            "--out", str(out), "--start-timeout", repr(options.start_timeout),
            "--reply-timeout", repr(options.reply_timeout), *network,
        ]
        if options.record_actions:
            coord_argv.append("--record-actions")
        coord = children.start("coordinator", coord_argv, logs / "coordinator.log", stdout=subprocess.PIPE)
        _reader(coord.stdout, lines)

        state = {"listening": [], "joined": False, "ready": False, "done": False, "episodes": 0, "eof": False}

        def pump(timeout: float) -> None:
            try:
                line = lines.get(timeout=timeout)
            except queue.Empty:
                return
            if line is None:
                state["eof"] = True
                return
            word, _, rest = line.partition(" ")
            if word == "listening":
                state["listening"].append(rest)
            elif word in ("joined", "ready", "done"):
                state[word] = True
            elif word == "progress":
                k = int(rest)
                if progress is not None and k > state["episodes"]:
                    progress(k - state["episodes"])
                state["episodes"] = k

        def check(phase: str) -> None:
            failed = children.first_failure()
            if failed is not None:
                name, rc, log_path = failed
                raise LaunchError(f"{name} exited with status {rc} {phase}; {log_path}:\n{_tail(log_path)}",
                                  children.pids)

        deadline = time.monotonic() + options.start_timeout
        while not state["joined"]:
            check("while opening its zenoh session")
            if state["eof"] or time.monotonic() > deadline:
                raise LaunchError(f"the coordinator did not open its session; {logs / 'coordinator.log'}:\n"
                                  f"{_tail(logs / 'coordinator.log')}", children.pids)
            pump(0.05)
        connect = ["--connect", state["listening"][0]] if embedded else network
        module_cmd = list(options.module_command or (options.python, "-m", "module_node"))
        agreement = [arg for key, value in scenario.to_dict()["agreement"].items()
                     for arg in ("--agreement", f"{key}={_toml_value(value)}")]
        for i in range(n):
            argv = [*module_cmd, "--run-id", run_id, "--module", str(i), "--seed", str(seed), "--run", str(run),
                    "--condition", condition, "--run-dir", str(run_dir), "--start-timeout", repr(options.start_timeout),
                    "--checkpoint-every", str(options.checkpoint_every), *agreement, *connect]
            children.start(f"module {i}", argv, logs / f"module-{i}.log")
        while not state["done"]:
            check("during the run" if state["ready"] else "before every module said Hello")
            if state["eof"] and not state["done"]:
                rc = coord.wait(options.stop_timeout)
                raise LaunchError(f"coordinator exited with status {rc}; {logs / 'coordinator.log'}:\n"
                                  f"{_tail(logs / 'coordinator.log')}", children.pids)
            pump(0.1)
        if not children.wait_all(options.stop_timeout + options.reply_timeout):
            raise LaunchError("processes did not exit after the run", children.pids)
        check("at the end")
        timing = json.loads((run_dir / TIMING_FILE).read_text())
        return LaunchResult(run_id=run_id, wall_s=time.perf_counter() - t0, pids=children.pids, timing=timing)
    finally:
        children.stop_all()
