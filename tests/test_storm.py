"""Storms (``dgaps faults --storm``): the seeded plan, the checks, and a small storm on real processes.

The small storm: 10 faults (restarts, hangs, partitions, a coordinator kill
that is resumed) over one 40-episode agree-end run of 6 modules, checked
from the run's own files: every episode once, no module learned from an
episode it did not take part in, a rising curve, no process left.
"""

import json

import numpy as np
import pytest

from coordinator.cli.main import main
from coordinator.faults.storm import QUIET_END, storm_events, took_part
from coordinator.processes.launcher import processes_mentioning

pytestmark = pytest.mark.timeout(400)


@pytest.mark.parametrize("seed", range(5))
def test_a_storm_plan_has_one_coordinator_kill_and_one_fault_per_module_at_a_time(seed):
    n, episodes, steps = 15, 200, 50
    events = storm_events(np.random.default_rng(seed), 60, n, episodes, steps)
    assert [ev["kind"] for ev in events].count("kill-coordinator") == 1
    assert 40 <= len(events) <= 60
    assert all(ev["episode"] < episodes - QUIET_END and 0 <= ev["step"] <= steps for ev in events)
    held: dict[int, int] = {}
    for ev in events:
        if ev["kind"] in ("kill", "hang"):
            i = ev["module"]
            assert ev["episode"] >= held.get(i, 0), (i, ev)  # back (and one more episode) before its next fault
            held[i] = 10**9 if ev["duration"] == 0 else ev["episode"] + ev["duration"] + 2
    assert sum(1 for ev in events if ev["kind"] == "kill" and ev["duration"] == 0) <= n // 3


def test_took_part_follows_losses_and_rejoins():
    events = [{"event": "lost", "module": 1, "episode": 3}, {"event": "rejoined", "module": 1, "episode": 6},
              {"event": "lost", "module": 2, "episode": 8}, {"event": "injected", "module": 0, "episode": 1}]
    part = took_part(events, 3, 10)
    assert part[0].all()
    assert part[1].tolist() == [True] * 4 + [False] * 2 + [True] * 4  # lost in 3: it was there when 3 began
    assert part[2].tolist() == [True] * 9 + [False]


@pytest.mark.slow
def test_a_small_storm_over_agree_end_is_clean(tmp_path, capsys):
    out = tmp_path / "storm"
    rc = main(["faults", "locomotion-15", "--modules", "6", "--episodes", "40", "--set", "episode.steps=15",
               "--set", "learning.alpha_start=0.5", "--set", "learning.alpha_end=0.5", "--storm", "10",
               "--condition", "agree-end", "--out", str(out), "--json"])
    [row] = json.loads(capsys.readouterr().out)
    assert rc == 0, row
    assert row["finished"] and row["episodes_once"] and row["learned_only_taking_part"] and row["left"] == []
    assert row["faults"] == 10 and row["kinds"]["kill-coordinator"] == 1
    assert row["lost"] >= 3 and row["rejoined"] >= 3 and row["did_not_rejoin"] == 0
    assert row["gain"] > 0
    assert processes_mentioning(str(out)) == []


def test_bad_storm_flags_are_one_line_errors(tmp_path, capsys):
    assert main(["faults", "locomotion-15", "--storm", "0", "--out", str(tmp_path)]) == 2
    assert "--storm must be at least 1" in capsys.readouterr().err


@pytest.mark.slow
def test_a_killed_module_is_reaped_during_the_run(tmp_path):
    """The launcher polls every child as it checks for failures, so a module the run SIGKILLs is no zombie."""
    import sys
    import time
    from pathlib import Path

    from coordinator.processes.launcher import _Children

    children = _Children(stop_timeout=5.0, env={}, marker="--marker-of-this-test")
    argv = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)", "--marker-of-this-test"]
    proc = children.start("module 3", argv, tmp_path / "m3.log")
    deadline = time.monotonic() + 30
    while proc.returncode is None and time.monotonic() < deadline:
        assert children.first_failure(modules_too=False) is None  # a module's death is the coordinator's business
        time.sleep(0.05)
    assert proc.returncode == -9
    assert not Path(f"/proc/{proc.pid}").exists()  # reaped: no zombie left in the process table


@pytest.mark.parametrize("condition", ["dgaps", "agree-end"])
def test_a_stalled_coordinator_reads_its_queue_before_it_times_anyone_out(condition):
    """Time jumps past every reply time-out while messages wait for the core (its process was descheduled):
    no module is lost, because a time-out fires only on a Timer, which the driver gives when nothing is queued.
    (Seen over zenoh under load: 'run aborted: every module is lost' after one late wake-up.)"""
    from coordinator.checks import assert_same_run
    from coordinator.engine.local import run_local
    from coordinator.core.coordinator_core import CoordinatorConfig
    from coordinator.core.exchange_clock import ClockTiming
    from coordinator.simulation.memory_stack import MemoryStack
    from protocol.messages import COORDINATOR_ID
    from scenarios.loader import load, replace, resized

    s = replace(resized(load("locomotion-15"), 4), "episode", steps=6, episodes=6)
    cfg = CoordinatorConfig(run_id="stall", scenario=s, condition=condition, seed=1, run=0, reply_timeout=1.0,
                            clock=ClockTiming(round_timeout=1e9))
    stack = MemoryStack(cfg, seed=1)
    stalls = [0]

    def stall_now_and_then() -> bool:
        waiting = sum(1 for (_, dst), q in stack.links.items() if q and dst == COORDINATOR_ID)
        if waiting >= 2 and stack.rng.random() < 0.2:
            stack.now += 10.0  # ten reply time-outs pass before the core reads what is waiting
            stalls[0] += 1
        return stack.core.done

    stack.run_until(stall_now_and_then)
    assert stalls[0] >= 5
    assert not [ev for ev in stack.events if ev.get("event") == "lost"]
    assert_same_run(stack.result(), run_local(s, condition, seed=1), theta_tol=1e-9)
