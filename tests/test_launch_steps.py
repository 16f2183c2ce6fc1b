"""The launcher's named steps driven without a process: the coordinator's lines, its fault requests, the checks.

``coordinator.processes.launcher.Launch`` is what ``launch_run`` drives; here its
``handle`` gets the coordinator's stdout lines one by one, its answers to fault
requests go to a buffer standing in for the coordinator's stdin, and ``check``
and ``follow`` meet children that failed. The real processes are
tests/test_zenoh_runtime.py's.
"""

import io
from types import SimpleNamespace

import pytest

from coordinator.faults.fault_control import parse_ack, request_line
from coordinator.processes.launcher import CoordinatorKilled, Launch, LaunchError, LaunchOptions


@pytest.fixture
def launch(small, out):
    done = []
    launch = Launch(small(4, modules=4), "agree-end", seed=0, run=0, out=out,
                    options=LaunchOptions(checkpoint_every=1), progress=done.append, resume=False)
    launch.coord = SimpleNamespace(stdin=io.BytesIO(), wait=lambda timeout: -9)
    launch.progress_calls = done
    return launch


def answers(launch) -> list[tuple[int, float | None, str]]:
    return [parse_ack(line) for line in launch.coord.stdin.getvalue().decode().splitlines()]


def test_the_coordinators_lines_say_what_the_launcher_waits_for(launch):
    for line in ("listening tcp/127.0.0.1:7000", "joined", "expect 0 1 2 3", "progress 2", "progress 2",
                 "progress 5", "ready", "not a word the coordinator says"):
        launch.handle(line)
    said = launch.said
    assert said.listening == ["tcp/127.0.0.1:7000"] and said.joined and said.ready and not said.done
    assert said.expect == [0, 1, 2, 3] and said.episodes == 5
    assert launch.progress_calls == [2, 3]  # each episode counted once
    launch.handle(None)
    assert said.eof and not said.done


def test_a_resume_starts_counting_from_its_episode(launch):
    launch.handle("resume 4")
    launch.handle("progress 6")
    assert launch.said.resume == 4 and launch.progress_calls == [2]


def test_a_fault_on_a_module_without_a_process_is_answered_not_done(launch):
    launch.handle(request_line(3, "kill", 1))
    launch.handle(request_line(4, "stop", 2))
    assert answers(launch) == [(3, None, "no process of module 1"), (4, None, "no process of module 2")]
    launch.handle("fault 5 explode 1")  # malformed: left to time out on the coordinator's side
    assert len(answers(launch)) == 2


def test_the_planned_coordinator_kill_ends_the_run_as_coordinator_killed(launch):
    launch.coord = SimpleNamespace(stdin=io.BytesIO(), wait=lambda timeout: -9, poll=lambda: -9, pid=1)
    launch.handle(request_line(7, "kill-coordinator", -1))
    assert launch.said.killed is not None and answers(launch) == []  # no answer comes to a dead coordinator
    launch.handle("progress 3")
    with pytest.raises(CoordinatorKilled, match="after 3 episode"):
        launch.follow()


def test_a_coordinator_gone_before_done_is_a_launch_error_quoting_its_log(launch):
    launch.logs.mkdir(parents=True)
    (launch.logs / "coordinator.log").write_text("first\nTraceback: the last words\n")
    launch.handle(None)
    with pytest.raises(LaunchError, match="coordinator exited with status -9(.|\n)*the last words"):
        launch.follow()
    with pytest.raises(LaunchError, match="did not open its session"):
        launch.wait_joined()


def test_a_failed_module_stops_the_run_only_until_every_module_said_hello(launch):
    failed = SimpleNamespace(pid=12345, poll=lambda: 3, returncode=3)
    log = launch.logs / "module-2.log"
    launch.children.procs.append(("module 2", failed, log))
    with pytest.raises(LaunchError, match="module 2 exited with status 3 before every module said Hello"):
        launch.check("before every module said Hello")
    launch.handle("ready")
    launch.check("during the run")  # now the coordinator's business: an inert block
    assert launch.children.exits() == {"module 2": 3}
