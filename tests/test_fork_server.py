"""The fork server (coordinator.processes.fork_server) with real processes.

A forked module is this process's child (adopted: its parent, its exit
status, signals), has its own session, log and ``python -m module_node``
command line; one the launcher never registered is found by the last sweep;
the server's death leaves its modules running and the next start goes
through subprocess. Every process started is stopped.
"""

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from coordinator.processes.fork_server import NOT_ADOPTED, ForkedProcess, subreaper
from coordinator.processes.launcher import FORK_SERVER, _Children, processes_mentioning

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

COMMAND = [sys.executable, "-m", "module_node"]


def _stat(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _children(tmp_path: Path, run_id: str) -> _Children:
    children = _Children(stop_timeout=5.0, env={}, marker=run_id)
    children.start_server([sys.executable, "-m", "coordinator.processes.fork_server", "--run-id", run_id,
                           "--run-dir", str(tmp_path)], tmp_path / "fork-server.log")
    assert children.server.wait_ready(200), (tmp_path / "fork-server.log").read_text()
    return children


@contextmanager
def _running(tmp_path: Path, run_id: str):
    """(run id, _Children with a ready fork server) as the launcher holds them; every process of it gone after."""
    with subreaper():
        children = _children(tmp_path, run_id)
        try:
            yield run_id, children
        finally:
            children.stop_all()
    assert processes_mentioning(run_id) == []


def _flags(run_id: str, tmp_path: Path, i: int, seed: int = 1) -> list[str]:
    """A module that waits for a coordinator that never comes (for a minute)."""
    settings = json.dumps({"seed": seed, "condition": "dgaps", "start_timeout": 60})
    return ["--run-id", run_id, "--module", str(i), "--settings", settings, "--run-dir", str(tmp_path),
            "--listen", "tcp/127.0.0.1:0"]


def test_a_forked_module_is_this_process_child_with_its_own_session_log_status_and_command_line(tmp_path, run_id):
    with _running(tmp_path, run_id) as (run_id, children):
        bad_log = tmp_path / "module-0.log"
        bad = children.start_module("module 0", COMMAND, _flags(run_id, tmp_path, 0, seed=-3), bad_log, 60)
        assert isinstance(bad, ForkedProcess)
        assert bad.wait(60) == 2  # argparse's status, as python -m module_node would exit
        assert "--settings: seed must be non-negative" in bad_log.read_text()
        waiting = children.start_module("module 1", COMMAND, _flags(run_id, tmp_path, 1), tmp_path / "module-1.log",
                                        60)
        assert isinstance(waiting, ForkedProcess)
        assert int(_stat(waiting.pid)[1]) == os.getpid()  # adopted: the launcher waits for it and signals it
        server = next(proc for name, proc, _ in children.procs if name == FORK_SERVER)
        # Out of this session and the server's from the start: Ctrl-C reaches the launcher alone.
        assert os.getsid(waiting.pid) not in (os.getsid(0), os.getsid(server.pid))
        title = Path(f"/proc/{waiting.pid}/cmdline").read_bytes().decode().replace("\0", " ")
        deadline = time.monotonic() + 30
        while "-m module_node" not in title and time.monotonic() < deadline:
            time.sleep(0.05)
            title = Path(f"/proc/{waiting.pid}/cmdline").read_bytes().decode().replace("\0", " ")
        assert f"-m module_node --run-id {run_id} --module 1 " in title
        # Adopted at once, every time (a module that took the launcher for its middle waited 5 s, then ran on).
        more = [children.start_module(f"module {i}", COMMAND, _flags(run_id, tmp_path, i), tmp_path / f"m{i}.log", 60)
                for i in range(2, 6)]
        for proc in more:
            deadline = time.monotonic() + 30
            while "-m module_node" not in Path(f"/proc/{proc.pid}/cmdline").read_text() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert int(_stat(proc.pid)[1]) == os.getpid()
        assert not any(NOT_ADOPTED in (tmp_path / f"m{i}.log").read_text() for i in range(2, 6))
        assert waiting.poll() is None
        children.signal(waiting, signal.SIGSTOP)
        deadline = time.monotonic() + 10
        while _stat(waiting.pid)[0] != "T" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _stat(waiting.pid)[0] == "T"
        children.signal(waiting, signal.SIGKILL)
        assert waiting.wait(10) == -signal.SIGKILL
        assert not Path(f"/proc/{waiting.pid}").exists()  # reaped here: no zombie


def test_stop_all_stops_the_server_its_modules_and_a_module_never_registered(tmp_path, run_id):
    with _running(tmp_path, run_id) as (run_id, children):
        known = children.start_module("module 0", COMMAND, _flags(run_id, tmp_path, 0), tmp_path / "m0.log", 60)
        # Forked but never registered (as if the launcher lost the answer): the last sweep must find it.
        lost = children.server.fork(_flags(run_id, tmp_path, 1), "lost module " + run_id, tmp_path / "m1.log", 60)
        assert lost is not None and lost.poll() is None
        assert len(processes_mentioning(run_id)) == 3
    assert known.returncode is not None
    assert not Path(f"/proc/{lost.pid}").exists()  # killed and reaped by the sweep


def test_modules_outlive_their_fork_server_and_the_next_start_goes_through_subprocess(tmp_path, run_id):
    with _running(tmp_path, run_id) as (run_id, children):
        first = children.start_module("module 0", COMMAND, _flags(run_id, tmp_path, 0), tmp_path / "m0.log", 60)
        server = next(proc for name, proc, _ in children.procs if name == FORK_SERVER)
        server.kill()
        server.wait(10)
        assert children.first_failure(modules_too=False) is None  # like a module's, after every Hello
        assert children.first_failure(modules_too=True)[0] == FORK_SERVER
        second = children.start_module("module 1", COMMAND, _flags(run_id, tmp_path, 1), tmp_path / "m1.log", 60)
        assert isinstance(second, subprocess.Popen)
        time.sleep(0.5)
        assert first.poll() is None and second.poll() is None
