"""Faults, bad input and durability: the sans-IO pieces, then real processes on loopback.

The process tests start real module and coordinator processes through
``coordinator.processes.launcher`` (or ``dgaps run``), inject faults from the
scenario's [faults], and check what docs/explanation/faults.md promises: a dead module
is seen and becomes an inert block, a restarted one rejoins from its
checkpoint, loss still learns, a killed coordinator's run resumes with every
episode once, and a hostile publisher changes nothing. Every test checks
afterwards that none of its processes is left.
"""

import json
import os
import threading
import time

import msgpack
import numpy as np
import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.engine.local import run_local
from coordinator.core.exchange_clock import ClockTiming, ExchangeClock
from coordinator.cli.fault_flags import parse_fault
from coordinator.core.journal import Journal, recover_rows
from coordinator.physics.lattice import initial_cells
from coordinator.processes.launcher import LaunchOptions, launch_run, processes_mentioning
from coordinator.results import read_metrics, smoothed
from protocol.streams import module_stream
from module_node import checkpoint
from module_node.checkpoint import Checkpoint
from module_node.cores import make_core
from protocol.messages import COORDINATOR_ID
from module_node.learner import Learner
from module_node.node import ModuleNode
from protocol import messages as m
from protocol.envelope import Seal
from protocol.errors import MAX_PAYLOAD, ProtocolError
from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport, free_loopback_endpoint
from scenarios.loader import Agreement, replace
from tests.reference import replay

N = 6
ROUNDS = 8
"""The averaging rounds an exchange may take here: few keep the exchange conditions quick."""


# ---------------------------------------------------------------------------
# Sans-IO pieces


def test_envelope_opens_only_this_runs_sealed_messages():
    key = "dgaps/run1/mod/1/x"
    seal = Seal("run1", b"k" * 32, sender=2)
    receiver = Seal("run1", b"k" * 32, sender=1)
    body = m.encode(m.Hello(module=1, pid=5, episodes_done=0))
    assert receiver.open(seal.seal(body, key), key) == body
    cases = {
        "foreign run": Seal("run2", b"k" * 32, sender=2).seal(body, key),
        "forged": Seal("run1", b"x" * 32, sender=2).seal(body, key),
        "malformed envelope": body,
        "oversized": b"DG\x02" + bytes(MAX_PAYLOAD + 600),
    }
    tampered = bytearray(seal.seal(body, key))
    tampered[-1] ^= 1
    cases["forged "] = bytes(tampered)
    cases["forged  "] = seal.seal(body, "dgaps/run1/mod/3/x")  # sealed for another receiver's key
    for reason, data in cases.items():
        with pytest.raises(ProtocolError) as info:
            receiver.open(data, key)
        assert info.value.reason == reason.strip()


def test_journal_drops_a_torn_row_and_rows_past_the_checkpoint(tmp_path):
    j = Journal(tmp_path, run=0)
    j.start(0)
    for e in range(4):
        j.append(e, 0.01, 1.0, e / 3, 10 + e, 0)
    with open(j.path, "a") as f:
        f.write("0,4,0.01,1.0,0.3")  # a crash in the middle of a row
    rows = recover_rows(j.path, 0)
    assert [r[1] for r in rows] == ["0", "1", "2", "3"]
    assert float(rows[1][4]) == 1 / 3  # floats round-trip exactly
    kept = j.start(3)  # resuming from a checkpoint after 3 episodes: row 3 is redone
    assert len(kept) == 3 and len(recover_rows(j.path, 0)) == 3
    with pytest.raises(ValueError, match="complete rows"):
        j.start(5)


def test_checkpoints_keep_two_generations_and_survive_a_crash_between_renames(tmp_path):
    th = [np.full((256, 9), float(k)) for k in range(4)]
    for k in (1, 2):
        checkpoint.save(tmp_path, 3, Checkpoint(th[k], k, {"g": {"s": k}}, {"rejected": {"stale": k}}))
    checkpoint.save(tmp_path, 3, Checkpoint(th[2] + 1, 2))  # same episodes: replaces, no new generation
    assert checkpoint.load(tmp_path, 3).episodes_done == 2
    assert np.array_equal(checkpoint.load(tmp_path, 3).theta, th[2] + 1)
    assert np.array_equal(checkpoint.load(tmp_path, 3, 1).theta, th[1])
    assert checkpoint.load(tmp_path, 3, 1).streams == {"g": {"s": 1}}
    assert checkpoint.load(tmp_path, 3, 0) is None
    # A crash after the theta moved to .prev but before its note did: notes are matched by hash.
    d = tmp_path / "modules"
    os.replace(d / "module-3.npy", d / "module-3.prev.npy")
    got = checkpoint.load(tmp_path, 3)
    assert got.episodes_done == 2 and np.array_equal(got.theta, th[2] + 1)
    assert got.sha256 == checkpoint.sha256_of(th[2] + 1)
    assert checkpoint.load(tmp_path, 3, 1) is None  # its theta was the one overwritten


def test_a_learner_that_missed_episodes_draws_what_the_engine_draws():
    steps = 7
    skipped = Learner(module_stream(3, 0, 2))
    skipped.begin(5, 0.1, 1.0, steps)
    u = module_stream(3, 0, 2).random(6 * steps)[5 * steps:]
    assert np.array_equal(skipped._u, u)
    with pytest.raises(ValueError, match="already at"):
        skipped.begin(2, 0.1, 1.0, steps)


def test_a_loss_notice_takes_effect_from_its_round_and_a_timed_out_round_is_reported_late():
    a = make_core("agree-end", 0, Agreement(tolerance=1e-9))
    a.start(0, 1.0, np.zeros((256, 9)), (1, 2, None, None), (0, 0), 0.0)
    out = a.tick(m.RoundTick(episode=0, round=0), 0.0)
    assert sorted(j for j, _ in out) == [1, 2]
    assert a.restrict([2], 1, 0.0) == []
    assert a.handle(m.RewardShare(episode=0, round=0, sender=2, value=3.0), 0.0) == []  # still waits for 1
    out = a.tick(m.RoundTick(episode=0, round=1), 0.0)  # the clock's timeout closed round 0
    late = [msg for j, msg in out if j == COORDINATOR_ID]
    assert late == [m.RoundDone(episode=0, round=0, module=0, converged=False, value=2.0)]
    assert [j for j, msg in out if j != COORDINATOR_ID] == [2] and a.neighbours == (2,)
    out = a.handle(m.RewardShare(episode=0, round=1, sender=2, value=2.0), 0.0)
    assert out[0][1].round == 1 and out[0][1].value == 2.0  # round 1 closes without module 1


def test_the_clock_stops_waiting_for_a_lost_module():
    clock = ExchangeClock("converge", max_rounds=5, timing=ClockTiming(round_timeout=1.0))
    clock.start(0, [0, 1, 2], 0.0)
    for i in (0, 1):
        clock.handle(m.RoundDone(episode=0, round=0, module=i, converged=False, value=0.0), 0.1)
    out = clock.lose(2, 0.2)
    assert [t.round for _, t in out] == [1, 1] and clock.live == (0, 1)
    assert clock.timeouts == 0
    clock.handle(m.RoundDone(episode=0, round=1, module=0, converged=False, value=0.0), 0.3)
    clock.poll(1.3)  # module 1's report is missing: the round closes by timeout
    assert clock.timeouts == 1


def test_a_module_marked_dead_asks_to_rejoin_and_a_notice_restricts_its_core():
    core = make_core("agree-end", 1, Agreement())
    node = ModuleNode(1, "agree-end", Learner(module_stream(0, 0, 1)), core, episodes_done=4)
    node.handle(m.Neighbours(episode=4, module=1, neighbours=[0], round=0), 0.0)
    node.handle(m.EpisodeStart(episode=4, alpha=0.1, beta=1.0, steps=2), 0.0)
    assert node.handle(m.ObserveAll(episode=4, step=0, observations=[3, -1]), 0.0) == []
    assert node.wants_hello
    node.wants_hello = False
    node.handle(m.ObserveAll(episode=4, step=1, observations=[3, -1]), 0.0)
    assert not node.wants_hello  # once per episode
    with pytest.raises(ProtocolError) as info:
        node.handle(m.EpisodeStart(episode=3, alpha=0.1, beta=1.0, steps=2), 0.0)
    assert info.value.reason == "stale"


@pytest.mark.parametrize("text, table", [
    ("kill:module=3,episode=5,step=10,duration=2", {"kind": "kill", "module": 3, "episode": 5, "step": 10, "duration": 2}),
    ("partition:group=0+1+2,episode=4", {"kind": "partition", "group": [0, 1, 2], "episode": 4}),
    ("kill-coordinator", {"kind": "kill-coordinator"}),
])
def test_fault_flags_parse(text, table):
    assert parse_fault(text) == table


@pytest.mark.parametrize("flags, message", [
    (["--fault", "explode:module=1"], "--fault explode:module=1: kind 'explode' is not one of"),
    (["--fault", "kill:module=x"], "module='x' is not an integer"),
    (["--fault", "kill:modul=1"], "KEY one of module, episode"),
    (["--fault", "kill:module=9"], "module = 9: the robot has modules 0..5"),
    (["--fault", "hang:step=11"], "step = 11: an episode has steps 0..9"),
    (["--fault", "kill:episode=-5"], "--fault kill:episode=-5: faults.events[0].episode = -5 outside"),
    (["--loss", "1.5"], "--loss 1.5: faults.loss = 1.5 outside 0.0..1.0"),
    (["--engine", "local", "--loss", "0.2"], "--loss needs --engine zenoh"),
    (["--engine", "local", "--record-actions"], "--record-actions needs --engine zenoh"),
    (["--reply-timeout", "0"], "--reply-timeout must be positive"),
])
def test_bad_fault_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    from coordinator.cli.main import main

    argv = ["run", "locomotion-15", "--modules", str(N), "--episodes", "4", "--set", "episode.steps=10",
            "--out", str(tmp_path)]
    if "--engine" not in flags:
        argv += ["--engine", "zenoh"]
    assert main(argv + flags) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert processes_mentioning(str(tmp_path)) == []


def test_the_fault_battery_is_a_valid_plan_for_any_size(small):
    from coordinator.faults.fault_plan import plan
    from coordinator.faults.battery import battery_scenarios, table

    for n, episodes in ((6, 4), (15, 12)):
        base = small(episodes, max_rounds=ROUNDS, modules=n)
        cases = battery_scenarios(base)
        assert list(cases)[0] == "none" and len(cases) == 8
        for name, sc in cases.items():
            planned = plan(sc.faults, 0, 0, n, episodes, sc.episode.steps)  # raises if a fault cannot happen
            assert all(1 <= f.episode < episodes and (f.until is None or f.until <= episodes) for f in planned)
    row = {"fault": "kill", "seen_ms": 11.6, "seen_by": "liveliness", "finished": True, "episodes_lost": 0,
           "episodes_twice": 0, "mean_dx": 0.1, "clean_mean_dx": 0.2, "wall_s": 3.0}
    lines = table([row]).splitlines()
    assert lines[0].split()[:3] == ["fault", "seen", "(ms)"] and "11.6" in lines[2] and "liveliness" in lines[2]


@pytest.mark.parametrize("flags, message", [
    (["--episodes", "2"], "--episodes must be at least 4"),
    (["--modules", "1"], "--modules must be at least 2"),
    (["--round-timeout", "-1"], "--round-timeout must be positive"),
])
def test_bad_faults_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    from coordinator.cli.main import main

    assert main(["faults", "locomotion-15", "--out", str(tmp_path), *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------
# Real processes


@pytest.mark.slow
def test_a_killed_module_is_seen_becomes_an_inert_block_and_its_neighbours_time_out(tmp_path, small, assert_gone):
    steps = 10
    scenario = small(6, steps, max_rounds=ROUNDS, events=[
        {"kind": "kill", "module": 4, "episode": 2, "step": 5},  # mid-episode
        {"kind": "kill", "module": 1, "episode": 3, "step": steps}])  # as its exchange starts
    options = LaunchOptions(record_actions=True, round_timeout=0.2, reply_timeout=2.0, start_timeout=60.0)
    result = launch_run(scenario, "agree-end", seed=5, run=0, out=tmp_path, options=options)
    lost = {ev["module"]: ev for ev in result.faults["events"] if ev["event"] == "lost"}
    assert sorted(lost) == [1, 4] and result.faults["lost_at_end"] == [1, 4]
    for ev in lost.values():
        assert ev["how"] == "liveliness" and 0 <= ev["seen_ms"] < 1000
    assert (lost[4]["episode"], lost[4]["step"], lost[1]["episode"]) == (2, 5, 3)
    # Module 1's neighbours waited for its share of round 0 until the round timeout, then went on without it.
    assert result.faults["round_timeouts"].get("3", 0) >= 1
    metrics = read_metrics(tmp_path / "run-0" / "metrics.csv")
    assert metrics["episode"].tolist() == list(range(6)) and metrics["rounds"][3] >= 2
    # The recorded actions replayed on the physics give the run's dx: module 4 stayed in the lattice.
    actions = np.load(tmp_path / "run-0" / "actions.npy")
    pos, dx = replay(scenario, 5, actions)
    assert np.array_equal(dx, metrics["dx"])
    assert (actions[2, 5:, 4] == -1).all() and (actions[3:, :, 4] == -1).all() and (actions[:2, :, 4] >= 0).all()
    frozen = pos[2, 5, 4]
    assert (pos[2, 5:, 4] == frozen).all()  # never moves again in the episode it died in
    start = np.array(initial_cells(N, 3)[4])
    assert (pos[3:, :, 4] == start).all()  # and stands in its start cell in the episodes after
    others = [j for j in range(N) if j != 4]
    assert not (pos[2, 5:, others] == frozen).all(axis=-1).any()  # its cell stays occupied: nobody enters it
    assert_gone(result.pids, str(tmp_path))


@pytest.mark.slow
def test_a_killed_module_restarts_from_its_checkpoint_and_a_hung_one_is_seen_and_resumes(tmp_path, small, assert_gone):
    scenario = small(7, max_rounds=ROUNDS, events=[
        {"kind": "kill", "module": 2, "episode": 2, "step": 3, "duration": 2},
        {"kind": "hang", "module": 4, "episode": 3, "step": 5, "duration": 1}])
    options = LaunchOptions(record_actions=True, checkpoint_every=1, reply_timeout=0.5, start_timeout=60.0)
    result = launch_run(scenario, "dgaps-mean", seed=2, run=0, out=tmp_path, options=options)
    faults = result.faults
    # Restarted from the checkpoint of its last completed episode (2), holding exactly that theta.
    [restart] = faults["restarts"]
    assert (restart["module"], restart["episodes_done"]) == (2, 2)
    assert restart["sha256"] != checkpoint.sha256_of(np.zeros((256, 9)))
    assert faults["origins"]["2"] == {"episodes_done": 2, "sha256": restart["sha256"]}
    events = faults["events"]
    lost = {ev["module"]: ev for ev in events if ev["event"] == "lost"}
    assert lost[2]["how"] == "liveliness"
    assert lost[4]["how"] == "timeout" and 500 <= lost[4]["seen_ms"] < 5000  # a hang: the reply timeout
    rejoined = {ev["module"]: ev["episode"] for ev in events if ev["event"] == "rejoined"}
    assert rejoined == {2: 4, 4: 4} and faults["lost_at_end"] == []
    actions = np.load(tmp_path / "run-0" / "actions.npy")
    assert (actions[2, 3:, 2] == -1).all() and (actions[3, :, 2] == -1).all() and (actions[4:, :, 2] >= 0).all()
    assert (actions[3, 5:, 4] == -1).all() and (actions[4:, :, 4] >= 0).all()
    final = checkpoint.load(tmp_path / "run-0", 2)
    assert final.episodes_done == 7 and final.sha256 != restart["sha256"]  # it learned on after rejoining
    assert faults["module_exits"] == {"module 2": -9}
    assert_gone(result.pids, str(tmp_path))


LOSS_SETTINGS = ("learning.alpha_start=0.5", "learning.alpha_end=0.5", "agreement.max_rounds=6")
LOSS_BOUND = 0.4
"""How far below the loss-free run's final smoothed dx a 20 %-loss run may end: measured over 6 seeds, the
difference (loss - clean, same seed) was +0.01 on average, sd 0.12, so 0.4 is over 3 sd (docs/explanation/faults.md)."""


@pytest.mark.slow
def test_twenty_percent_loss_on_agree_end_finishes_and_still_learns(tmp_path, small, assert_gone):
    clean = small(60, 15, max_rounds=ROUNDS, settings=LOSS_SETTINGS)
    lossy = replace(clean, "faults", loss=0.2)
    options = LaunchOptions(round_timeout=0.05, reply_timeout=2.0, start_timeout=60.0)
    result = launch_run(lossy, "agree-end", seed=1, run=0, out=tmp_path, options=options)
    dx = read_metrics(tmp_path / "run-0" / "metrics.csv")["dx"]
    reference = run_local(clean, "agree-end", seed=1).dx  # = the zenoh run without loss
    assert len(dx) == 60
    assert sum(v["dropped"] for v in result.faults["impairment"].values()) > 100
    assert smoothed(dx)[-1] > smoothed(reference)[-1] - LOSS_BOUND
    assert dx[-20:].mean() > dx[:10].mean() + 0.2  # it learned (measured gains 0.33 to 0.80 with loss)
    assert_gone(result.pids, str(tmp_path))


@pytest.mark.slow
def test_a_killed_coordinators_run_resumes_with_every_episode_once(tmp_path, capsys, small, out):
    from coordinator.cli.main import main

    argv = ["run", "locomotion-15", "--engine", "zenoh", "--modules", str(N), "--episodes", "10",
            "--set", "episode.steps=12", "--condition", "dgaps", "--checkpoint-every", "2",
            "--fault", "kill-coordinator:episode=5,step=7", "--out", str(out)]
    assert main(argv) == 1
    assert "--resume" in capsys.readouterr().err
    journal = out / "run-0" / "episodes.csv"
    assert len(recover_rows(journal, 0)) == 5  # episodes 0..4 completed; checkpoint after 4
    with open(journal, "a") as f:
        f.write("0,5,0.0099,1.0,0.1")  # as if the crash had torn a row
    assert main(argv + ["--resume"]) == 0
    metrics = read_metrics(out / "run-0" / "metrics.csv")
    assert metrics["episode"].tolist() == list(range(10))
    # continued exactly: same streams, same theta (dx, moves, rounds; theta exactly)
    assert_same_run(run_of_dir(out / "run-0"), run_local(small(10, 12, max_rounds=ROUNDS), "dgaps", seed=0))
    events = json.loads((out / "summary.json").read_text())["faults"]["0"]["events"]
    assert [ev["event"] for ev in events] == ["injected", "resumed"]
    assert events[1]["episode"] == 4  # from the last checkpoint: episode 4 was played again, counted once
    assert processes_mentioning(str(tmp_path)) == []


def _hostile(endpoint: str, stop: threading.Event, found: dict) -> None:
    """A peer on the run's network: learns the run id from the keys it hears, then floods the run's keys."""
    me = ZenohTransport(ZenohOptions(listen=(endpoint,)), "dgaps/**")
    try:
        while "run" not in found and not stop.is_set():
            event = me.recv(0.1)
            if isinstance(event, Delivery):
                found["run"] = event.key.split("/")[1]
        if stop.is_set():
            return
        run = found["run"]
        prefix = f"dgaps/{run}"
        stranger = Seal(run, os.urandom(32), sender=0)  # the right run id, not the run's key
        other_run = Seal("0123456789abcdef", os.urandom(32), sender=0)
        lies = [m.encode(msg) for msg in (
            m.RewardShare(episode=e, round=r, sender=j, value=1e6) for e in range(8) for r in range(3) for j in range(N))]
        lies += [m.encode(m.Act(episode=e, step=0, module=j, action=8)) for e in range(8) for j in range(N)]
        lies += [m.encode(m.EpisodeEnd(episode=e, module=j, reward=1e6, mean_reward=1e6))
                 for e in range(8) for j in range(N)]
        keys = [f"{prefix}/coord/in", f"{prefix}/mod/*/all"] + [
            f"{prefix}/mod/{j}/{kind}" for j in range(N) for kind in ("x", "ctl", "place")]
        k = 0
        while not stop.is_set():
            key = keys[k % len(keys)]
            lie = lies[k % len(lies)]
            for data in (os.urandom(40), msgpack.packb({"kind": "act", "version": 1}), lie,
                         stranger.seal(lie, key), other_run.seal(lie, key), b"DG\x02\x10" + os.urandom(20)):
                me.send(key, data)
            if k % 200 == 0:
                me.send(key, b"DG\x02" + os.urandom(MAX_PAYLOAD + 1024))
            found["sent"] = found.get("sent", 0) + 1
            k += 1
            time.sleep(0.005)
    finally:
        me.close()


@pytest.mark.slow
def test_a_hostile_publisher_changes_nothing_and_is_counted(tmp_path, small, assert_gone):
    scenario = small(10, max_rounds=ROUNDS)
    endpoint = free_loopback_endpoint()
    stop, found = threading.Event(), {}
    hostile = threading.Thread(target=_hostile, args=(endpoint, stop, found))
    hostile.start()
    try:
        result = launch_run(scenario, "agree-end", seed=9, run=0, out=tmp_path,
                            options=LaunchOptions(connect=(endpoint,), start_timeout=60.0))
    finally:
        stop.set()
        hostile.join(30)
    assert found["run"] == result.run_id and found["sent"] > 50
    # nothing learned from them: dx, moves; theta exactly (rounds: a late round's end is real time's)
    assert_same_run(run_of_dir(tmp_path / "run-0"), run_local(scenario, "agree-end", seed=9), ignore=("rounds",))
    rejected = result.timing["rejected"]
    assert set(rejected) == {"coordinator", *(f"module-{i}" for i in range(N))}
    for who, reasons in rejected.items():
        for reason in ("malformed envelope", "forged", "foreign run"):
            assert reasons.get(reason, 0) > 0, (who, reason, reasons)
    assert sum(r.get("oversized", 0) for r in rejected.values()) > 0
    assert_gone(result.pids, str(tmp_path))
