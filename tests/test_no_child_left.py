"""No child left, ever: signals at random moments of a zenoh run's start-up, run and shutdown.

Each try starts ``dgaps run --engine zenoh`` (3 modules, a few short
episodes), sends it SIGINT or SIGTERM (sometimes a second one while it
stops) at a seeded random moment of one of four windows (the launcher's
own start-up, the modules' start-up, the run, the shutdown: measured on a
first, unsignalled run), and then looks for any process with the try's
output directory on its command line: there must be none the moment the
launcher has exited. A launcher killed outright (SIGKILL, no chance to
clean up) leaves children that notice within seconds and stop by
themselves. Bounded: about a minute in all.
"""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from coordinator.processes.launcher import processes_mentioning

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

BUDGET_S = 30.0
"""Seconds of tries after the first, unsignalled run that measures when each phase comes (at least one per phase)."""


def _command(out) -> list[str]:
    return [sys.executable, "-m", "coordinator.cli.main", "run", "locomotion-15", "--engine", "zenoh",
            "--modules", "3", "--episodes", "6", "--set", "episode.steps=6", "--condition", "dgaps",
            "--checkpoint-every", "2", "--out", str(out)]


def _start(out, preexec_fn) -> subprocess.Popen:
    return subprocess.Popen(_command(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=preexec_fn)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)


def _moments(out) -> dict[str, float]:
    """When the run in out reached each mark, from its files: a module's log, the first episode, its end."""
    run = out / "run-0"
    marks = {"modules": lambda: any((run / "logs").glob("module-*.log")),
             "episode": lambda: (run / "episodes.csv").exists() and (run / "episodes.csv").read_text().count("\n") > 1,
             "end": lambda: (run / "metrics.csv").exists()}
    return {name: seen for name, seen in marks.items() if seen()}


def test_signals_at_random_moments_of_start_up_run_and_shutdown_leave_no_process(tmp_path, sigint_at_default):
    rng = np.random.default_rng(14)
    first = tmp_path / "clean"
    t0 = time.monotonic()
    proc = _start(first, sigint_at_default)
    reached: dict[str, float] = {}
    try:
        while proc.poll() is None and time.monotonic() - t0 < 120:
            reached.update({k: time.monotonic() - t0 for k in _moments(first) if k not in reached})
            time.sleep(0.02)
        rc = proc.wait(10)
    finally:
        _stop(proc)
    length = time.monotonic() - t0
    assert rc == 0, proc.stderr.read()
    assert processes_mentioning(str(first)) == []
    assert set(reached) == {"modules", "episode", "end"}
    # Windows of the launcher's life, from the clean run: before the modules, their start-up, the run, the end.
    windows = {"launcher start-up": (0.0, reached["modules"]), "module start-up": (reached["modules"], reached["episode"]),
               "run": (reached["episode"], reached["end"]), "shutdown": (reached["end"] - 0.3, length + 0.2)}
    tries, aimed = 0, []
    end = time.monotonic() + BUDGET_S
    while tries < len(windows) or time.monotonic() < end:
        name = list(windows)[tries % len(windows)]
        lo, hi = windows[name]
        at = lo + rng.random() * max(0.0, hi - lo)
        sig = signal.SIGINT if rng.random() < 0.5 else signal.SIGTERM
        out = tmp_path / f"try-{tries}"
        proc = _start(out, sigint_at_default)
        try:
            time.sleep(at)
            if proc.poll() is None:
                proc.send_signal(sig)
                if rng.random() < 0.4:  # a second signal while it stops
                    time.sleep(rng.random() * 0.5)
                    if proc.poll() is None:
                        proc.send_signal(signal.SIGINT)
            rc = proc.wait(60)
        finally:
            _stop(proc)
        left = processes_mentioning(str(out))
        assert left == [], (tries, name, at, sig, left)
        # 130: interrupted; killed by the signal itself: before the handlers are set, or a second one at exit;
        # 1 with CPython's own "Fatal Python error: init_...": a SIGINT while the interpreter itself starts.
        err = proc.stderr.read()
        assert rc in (0, 130, -signal.SIGINT, -signal.SIGTERM) or (rc == 1 and b"Fatal Python error: init_" in err), \
            (tries, name, rc, err)
        aimed.append((name, round(at, 2), rc))
        tries += 1
    assert sum(rc == 130 for _, _, rc in aimed) >= len(windows) - 1, aimed  # the signals came before the end


def test_children_of_a_killed_launcher_stop_by_themselves(tmp_path, sigint_at_default):
    out = tmp_path / "out"
    proc = _start(out, sigint_at_default)
    try:
        deadline = time.monotonic() + 90
        while len(processes_mentioning(str(out))) < 1 + 1 + 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        proc.kill()  # no chance to stop anything
        proc.wait(10)
        deadline = time.monotonic() + 20
        while processes_mentioning(str(out)) and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        _stop(proc)
    assert processes_mentioning(str(out)) == []
