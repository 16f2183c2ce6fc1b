"""Shared fixtures, and the line between the two tiers of the suite.

``python -m pytest -q`` runs everything (what CI runs). ``python -m pytest -q -m "not slow"`` is the
fast tier, for while changing a core: every sans-IO core in this one process. A test that starts a
process, a zenoh session, a network namespace or Dask is marked ``slow``; the guard below fails an
unmarked test that does, naming what it started.

Every message our own code sends is checked as it is sent (``protocol.messages.check_sends``), in this
process and, through the environment, in every process a test starts.
"""

import os
import signal
import socket
import sys
from collections.abc import Sequence

import _posixsubprocess
import pytest
import zenoh

from protocol.keys import new_run_id
from protocol.messages import CHECK_SENDS_ENV, check_sends, checking_sends
from scenarios.loader import Scenario, load, replace, with_overrides

SLOW = "slow"

os.environ[CHECK_SENDS_ENV] = "1"
check_sends(True)

_fast = {"test": None, "refused": []}
"""The node id of the running test while it is not marked slow (None otherwise): the guard's switch."""

_AUDITED = {
    "subprocess.Popen": "a process",
    "os.fork": "a process (fork)",
    "os.forkpty": "a process (forkpty)",
    "os.posix_spawn": "a process (posix_spawn)",
    "os.spawn": "a process (spawn)",
    "os.exec": "a program (exec)",
    "os.system": "a shell (os.system)",
    "socket.bind": "a network socket (bind)",
    "socket.connect": "a network socket (connect)",
}
"""Audit events a fast test must not raise (https://docs.python.org/3/library/audit_events.html)."""

_NETWORK = (socket.AF_INET, socket.AF_INET6)


class SlowOnly(RuntimeError):
    """Raised where a test not marked slow starts what only a slow test may."""


def _refuse(what: str) -> None:
    test = _fast["test"]
    if test is not None:
        _fast["refused"].append(what)
        raise SlowOnly(f"{test} started {what} but is not marked slow: mark it @pytest.mark.slow "
                       f"(or the whole file: pytestmark = pytest.mark.slow)")


def _audit(event: str, args: tuple) -> None:
    what = _AUDITED.get(event)
    if what is None or _fast["test"] is None:
        return
    if event.startswith("socket.") and args[0].family not in _NETWORK:
        return  # a local socketpair or unix socket is no network
    _refuse(what)


def _guarded(original, what: str):
    def guarded(*args, **kwargs):
        _refuse(what)
        return original(*args, **kwargs)
    return guarded


sys.addaudithook(_audit)  # cannot be removed: the switch above turns it off between fast tests
# multiprocessing's spawn and forkserver start children through fork_exec without an audit event; zenoh
# opens its sockets in Rust, out of the audit hook's sight.
_posixsubprocess.fork_exec = _guarded(_posixsubprocess.fork_exec, "a process (fork_exec)")
zenoh.open = _guarded(zenoh.open, "a zenoh session")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Guard a fast test's setup (module-scoped fixtures it is the first to need included) and call."""
    _fast.update(test=None if item.get_closest_marker(SLOW) else item.nodeid, refused=[])


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_teardown(item, nextitem):
    """Not its teardown: a fast test that ends a module may tear down a slow test's module fixture."""
    _fast["test"] = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A fast test that started something slow fails, even where it caught the guard's exception."""
    report = yield
    refused = _fast.get("refused")
    if refused and report.when in ("setup", "call"):
        if report.passed:
            report.outcome = "failed"
            report.longrepr = f"{item.nodeid} started {', '.join(refused)} but is not marked slow"
        _fast["refused"] = []
    return report


# ---------------------------------------------------------------------------
# Fixtures


FAST_LEARNING = {"alpha_start": 0.5, "alpha_end": 0.2, "alpha_decay": 20}
"""A large learning rate: the policy moves within a few episodes."""


def small_scenario(episodes: int | None = None, steps: int = 10, *, modules: int = 6, width: int = 3,
                   schedule: str = "sequential", max_rounds: int | None = None, fast_learning: bool = False,
                   events: Sequence[dict] = (), settings: Sequence[str] = ()) -> Scenario:
    """locomotion-15 cut down to a few modules and steps; None keeps the scenario's value.

    events: the [faults] events; settings: more 'section.key=value' assignments (as ``--set``).
    """
    s = replace(load("locomotion-15"), "robot", modules=modules, width=width)
    s = replace(s, "episode", steps=steps, schedule=schedule, **({} if episodes is None else {"episodes": episodes}))
    if fast_learning:
        s = replace(s, "learning", **FAST_LEARNING)
    if max_rounds is not None:
        s = replace(s, "agreement", max_rounds=max_rounds)
    if events:
        s = replace(s, "faults", events=list(events))
    return with_overrides(s, list(settings))


@pytest.fixture(scope="session")
def small():
    """The suite's one small-scenario builder: ``small(episodes, steps, modules=..., ...)``."""
    return small_scenario


@pytest.fixture
def out(tmp_path):
    """A run's output directory, not yet made (the launcher and the CLI make it)."""
    return tmp_path / "out"


@pytest.fixture
def sends_checked():
    """``sends_checked(on)`` sets the send-side check for one test (the suite runs with it on); restored after."""
    before = checking_sends()
    yield check_sends
    check_sends(before)


@pytest.fixture
def run_id():
    """A fresh random run id, for zenoh keys no other run on the machine uses."""
    return new_run_id()


def _sigint_at_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def sigint_at_default():
    """Popen's preexec_fn: SIGINT at its default, whatever this test process inherited.

    A background job of a non-interactive shell (`cmd &` in a script, as a CI runner may start pytest)
    inherits SIGINT ignored, and a launcher rightly keeps an ignored SIGINT ignored; a test of Ctrl-C
    must send it to a launcher that has it.
    """
    return _sigint_at_default


def _assert_gone(pids, marker: str) -> None:
    from coordinator.processes.launcher import processes_mentioning

    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert processes_mentioning(marker) == []


@pytest.fixture(scope="session")
def assert_gone():
    """assert_gone(pids, marker): none of pids lives, and no process has marker on its command line."""
    return _assert_gone
