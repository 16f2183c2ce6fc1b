"""The fork server: one process that imports a module's code once and forks every module process of a run.

Core objects: ``serve`` (the server's life, ``python -m
coordinator.processes.fork_server``), ``ForkServer`` (the launcher's end: wait
until it is ready, have it fork a module), ``ForkedProcess`` (a forked
module as the launcher holds it: the part of ``subprocess.Popen`` the
launcher uses) and ``subreaper`` (the launcher adopts what the server forks).

Why: a module process spends most of its start-up importing numpy, msgpack,
zenoh and the project (and, when counters travel, loading numba and the
compiled kernels from their cache); N + 1 processes doing that on a small
machine make the start-up grow with N. The server does it once
(``module_node.preload.prepare``, then ``module_node.process``, then for
counter-carrying conditions ``warm_caches``), freezes its objects out of
the garbage collector's reach (so the children's reference counting copies
fewer of the shared pages) and then forks a module per request, each child
calling ``module_node.process.main`` with the flags ``python -m
module_node`` would get. A zenoh session's threads do not survive a fork,
so the server never opens one; every child opens its own after the fork.

Adoption: the server forks twice (server, middle, module) and the middle
exits at once, so the module is re-parented to the nearest subreaper, the
launcher (``PR_SET_CHILD_SUBREAPER``, set for as long as a run uses the
server). The module is then the launcher's child as if subprocess had
started it: the launcher waits for it (its exit status, no pid reuse
before), signals it (faults, stop), finds it in its last sweep, and the
module watches the launcher as its parent (``module_node.parent``). The
server answers a request only after the middle is reaped, that is after the
module is adopted. The child takes its own session (Ctrl-C reaches the
launcher alone), writes its stderr to its log, reads and writes /dev/null
on stdin and stdout, and shows the command line ``python -m module_node``
would have (setproctitle), which names its run. The server itself is one of
the launcher's children (its command line names the run too), stops at the
end of its input (the launcher closes it at the end of the run, or dies)
and is terminated with the rest.

Requests and answers are lines on the server's stdin and stdout: ``ready``
once it has imported; then per JSON request ``{"args": [...], "title":
"...", "log": "..."}`` the module's pid.
"""

import ctypes
import gc
import json
import os
import subprocess
import sys
import threading
import time
import traceback
from contextlib import contextmanager
from pathlib import Path

from coordinator.processes.pipe_lines import PipeLines

READY = b"ready"
"""The server's first line: it has imported what its modules need."""
PR_SET_CHILD_SUBREAPER = 36
"""prctl option (linux/prctl.h): orphaned descendants are re-parented to this process."""
ADOPTION_TIMEOUT = 5.0
"""Seconds a forked module waits for its middle process to exit (it exits right after the fork)."""
NOT_ADOPTED = f"fork server: this module's middle process was still there after {ADOPTION_TIMEOUT:g} s"
"""The line a module writes to its log if it went on unadopted (it then stops: its parent is not the launcher)."""

_subreaper = {"runs": 0, "lock": threading.Lock()}


def _prctl_subreaper(on: bool) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_CHILD_SUBREAPER) failed")


@contextmanager
def subreaper():
    """This process adopts its orphaned descendants during the block (counted: runs may overlap in threads)."""
    with _subreaper["lock"]:
        if _subreaper["runs"] == 0:
            _prctl_subreaper(True)
        _subreaper["runs"] += 1
    try:
        yield
    finally:
        with _subreaper["lock"]:
            _subreaper["runs"] -= 1
            if _subreaper["runs"] == 0:
                _prctl_subreaper(False)


# ---------------------------------------------------------------------------
# The launcher's end


class ForkedProcess:
    """A module forked by the server and adopted by this process; polled, waited and signalled like a Popen."""

    stdin = None
    stdout = None

    def __init__(self, pid: int, title: str):
        self.pid = pid
        self.args = title
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not adopted after all: nothing of it to wait for
                self.returncode = -1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(delay if deadline is None else min(delay, max(0.0, deadline - time.monotonic())))
            delay = min(2 * delay, 0.05)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        # Not yet waited for, so the pid is still this process's (a zombie keeps it): no other process is hit.
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(15)

    def kill(self) -> None:
        self.send_signal(9)


class ForkServer:
    """The launcher's end of a running server (a Popen with stdin and stdout pipes)."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self._lines = PipeLines(proc.stdout.fileno())

    def _line(self, timeout: float) -> bytes | None:
        """The server's next line; None at its end or after timeout seconds."""
        return self._lines.next(time.monotonic() + timeout)

    def wait_ready(self, timeout: float) -> bool:
        """Whether the server said it is ready within timeout seconds."""
        return self._line(timeout) == READY

    def fork(self, args: list[str], title: str, log_path: Path, timeout: float) -> ForkedProcess | None:
        """A module started with these flags, adopted by this process; None if the server cannot answer."""
        if self.proc.poll() is not None:
            return None
        request = json.dumps({"args": args, "title": title, "log": str(log_path)}) + "\n"
        try:
            self.proc.stdin.write(request.encode())
            self.proc.stdin.flush()
        except OSError:
            return None
        line = self._line(timeout)
        if line is None or not line.isdigit() or int(line) == 0:  # 0: the server could not fork
            return None
        return ForkedProcess(int(line), title)

    def close(self) -> None:
        """End the server's input: it exits once its last fork is done."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass


# ---------------------------------------------------------------------------
# The server


def _child(args: list[str], title: str, log: str, middle: int) -> None:
    """In the forked module: wait to be adopted, take its own session and files, run the module, exit."""
    rc = 1
    try:
        deadline = time.monotonic() + ADOPTION_TIMEOUT
        while os.getppid() == middle and time.monotonic() < deadline:
            time.sleep(0.0002)
        os.setsid()
        log_fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDWR)
        for fd, target in ((0, null), (1, null), (2, log_fd)):
            os.dup2(target, fd)
        os.close(log_fd)
        os.close(null)
        if os.getppid() == middle:
            print(NOT_ADOPTED, file=sys.stderr, flush=True)
        import setproctitle

        setproctitle.setproctitle(title)
        from module_node.process import main

        rc = main(args)
    except SystemExit as exc:  # argparse's error (2) or a bare exit
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(rc)


def _fork(request: dict) -> int:
    """Fork the requested module through a middle process that exits at once; the module's pid."""
    read_end, write_end = os.pipe()
    middle = os.fork()
    if middle == 0:
        try:
            os.close(read_end)
            os.setsid()  # out of the server's session before the module exists (it takes its own then)
            me = os.getpid()  # not the child's getppid(): the middle may be gone (and the child adopted) by then
            child = os.fork()
            if child == 0:
                os.close(write_end)
                _child(request["args"], request["title"], request["log"], me)
            os.write(write_end, str(child).encode())
        finally:
            os._exit(0)
    os.close(write_end)
    data = b""
    while chunk := os.read(read_end, 64):
        data += chunk
    os.close(read_end)
    os.waitpid(middle, 0)  # the middle is gone: its child is adopted by the launcher
    return int(data)


def serve(compiled: bool) -> int:
    """Import once, say ready, fork a module per request line until the input ends."""
    from module_node.preload import prepare

    prepare()
    from module_node import process

    if compiled:
        process.warm_caches()
    gc.collect()
    gc.freeze()
    os.write(1, READY + b"\n")
    for line in sys.stdin.buffer:
        try:
            pid = _fork(json.loads(line))
        except (OSError, ValueError, KeyError) as exc:
            print(f"fork server: could not start a module: {exc}", file=sys.stderr, flush=True)
            pid = 0
        os.write(1, b"%d\n" % pid)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m coordinator.processes.fork_server",
                                description="Fork the module processes of one dgaps run (the launcher starts it).")
    p.add_argument("--run-id", required=True, help="the run's id (names the run on this command line)")
    p.add_argument("--run-dir", required=True, help="the run's directory (names the run on this command line)")
    p.add_argument("--compiled", action="store_true", help="load numba and the compiled kernels before forking")
    args = p.parse_args(argv)
    return serve(args.compiled)


if __name__ == "__main__":
    sys.exit(main())
