"""What a zenoh run really puts on the wire: every process's counts, consistent with each other and the run in memory.

A small real run (4 module processes and the coordinator on loopback,
agree-rc under the sequential schedule, so re-asks and exchange rounds both
happen) writes ``run-<r>/wire/*.json`` (``protocol.wire_count``); the tests
check that what was put is what was delivered (one receiver per put, every
module per broadcast, every partner per share), that the envelope adds the same bytes to every
message, and that ``dgaps bandwidth --run`` finds the same messages and
payload bytes per kind as the run replayed in memory (every kind the
schedule fixes: all but Hello, which carries a pid, and Bye, a reason);
and that ``--tensorboard``'s writer logs each episode's sealed bytes from them.
"""

import contextlib
import io
import json
from collections import Counter

import numpy as np
import pytest
from tbparse import SummaryReader

from coordinator.analysis import bandwidth as bw
from coordinator.analysis import tensorboard
from coordinator.cli.main import main
from coordinator.engine.local import run_local
from coordinator.processes.launcher import LaunchOptions, launch_run
from protocol import messages as m
from protocol import wire_count
from protocol.envelope import Seal, run_key
from scenarios.loader import load, replace, with_overrides

pytestmark = pytest.mark.timeout(300)

N = 4
EPISODES = 3
ONE_RECEIVER = ("act", "episode_end", "observe", "placement", "round_done", "update_done", "neighbours")
"""Kinds put on one module's or the coordinator's key: each put is one delivery."""
PARTNERS = ("experience_share",)
"""Kinds put once on the key naming every partner of the sender: one delivery per partner."""
BROADCAST = ("episode_start", "observe_all", "shutdown")
"""Kinds put once on the broadcast key: N deliveries each."""
NOT_FIXED = ("hello", "bye")
"""Kinds whose bytes the schedule does not fix (a pid; the reason's text)."""


@pytest.fixture(scope="module")
def zenoh_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("wire")
    s = replace(load("locomotion-15"), "robot", modules=N, width=2)
    s = replace(s, "episode", episodes=EPISODES, steps=10, schedule="sequential")
    s = with_overrides(s, ["agreement.max_rounds=6"])
    result = launch_run(s, "agree-rc", seed=3, run=0, out=out,
                        options=LaunchOptions(start_timeout=60.0, reply_timeout=30.0))
    assert result.timing["reasks_per_step"] > 0  # the sequential schedule's Observe is exercised
    return out, result.run_id


@pytest.fixture(scope="module")
def report(zenoh_run):
    return bw.wire_report(zenoh_run[0] / "run-0")


@pytest.mark.slow
def test_every_process_wrote_its_counts(zenoh_run, report):
    out, _ = zenoh_run
    files = sorted(p.name for p in (out / "run-0" / wire_count.WIRE_DIR).iterdir())
    assert files == ["coordinator.json", *(f"module-{i}.json" for i in range(N))]
    assert report["processes"] == ["coordinator", *(f"module-{i}" for i in range(N))]
    head = json.loads((out / "run-0" / "wire" / "coordinator.json").read_text())
    assert (head["condition"], head["seed"], head["run"]) == ("agree-rc", 3, 0)
    for i in range(N):
        rows = wire_count.read(wire_count.wire_file(out / "run-0", i))["rows"]
        episodes = {r["episode"] for r in rows if r["kind"] == "experience_share"}
        assert episodes == set(range(EPISODES))  # counted per episode, by the message's own episode


@pytest.mark.slow
def test_what_is_put_is_what_is_delivered(report):
    kinds = report["kinds"]
    for kind in ONE_RECEIVER:
        assert kinds[kind]["sent"] == kinds[kind]["received"], kind
    for kind in BROADCAST:
        sent, got = kinds[kind]["sent"], kinds[kind]["received"]
        assert got["messages"] == N * sent["messages"] and got["payload_bytes"] == N * sent["payload_bytes"], kind
    for kind in PARTNERS:
        sent, got = kinds[kind]["sent"], kinds[kind]["received"]
        for what in ("messages", "payload_bytes"):  # 1 to 3 partners each among 4 modules (2 x 2 at the start)
            assert sent[what] < got[what] <= (N - 1) * sent[what], (kind, what)
    assert kinds["experience_share"]["sent"]["payload_bytes"] > 0
    assert "rejected" not in kinds


@pytest.mark.slow
def test_the_envelope_adds_the_same_bytes_to_every_message(zenoh_run, report):
    _, run_id = zenoh_run
    header = len(Seal(run_id, run_key(run_id)[0], sender=0).seal(b"", "any/key"))
    for kind, both in report["kinds"].items():
        for direction, d in both.items():
            assert d["sealed_bytes"] - d["payload_bytes"] == header * d["messages"], (kind, direction)


@pytest.mark.slow
def test_wire_counts_are_the_run_in_memory(report):
    mem = report["memory"]
    assert mem is not None
    for kind, z in report["kinds"].items():
        if kind in NOT_FIXED:
            continue
        assert mem["kinds"][kind] == {"messages": z["received"]["messages"],
                                      "payload_bytes": z["received"]["payload_bytes"]}, kind
    assert set(mem["kinds"]) == set(report["kinds"])


@pytest.mark.slow
def test_the_engines_bytes_are_the_zenoh_runs_deliveries(zenoh_run):
    out, _ = zenoh_run
    s = load(out / "run-0" / "scenario.toml")
    want = run_local(s, "agree-rc", seed=3, run=0).wire
    np.testing.assert_array_equal(bw.exchange_delivered_per_episode(out / "run-0", EPISODES), want)


@pytest.mark.slow
def test_parameter_averaging_on_zenoh_puts_the_engines_bytes_on_the_wire(tmp_path):
    s = replace(load("locomotion-15"), "robot", modules=N, width=2)
    s = replace(s, "episode", episodes=EPISODES, steps=10, schedule="sequential")
    s = with_overrides(s, ["agreement.max_rounds=6", "agreement.parameter_rounds=2", "learning.alpha_start=0.5"])
    launch_run(s, "params-agree", seed=3, run=0, out=tmp_path,
               options=LaunchOptions(start_timeout=60.0, reply_timeout=30.0))
    want = run_local(s, "params-agree", seed=3, run=0)
    got = bw.exchange_delivered_per_episode(tmp_path / "run-0", EPISODES)
    np.testing.assert_array_equal(got, want.wire)
    theta = np.load(tmp_path / "run-0" / "theta.npy")
    assert np.abs(theta).max() > 0.01 and np.abs(theta - want.theta).max() < 1e-9


@pytest.mark.slow
def test_the_command_prints_them_side_by_side(zenoh_run, tmp_path):
    out, _ = zenoh_run
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bandwidth", "--run", str(out), "--out", str(tmp_path)]) == 0
    text = buf.getvalue()
    row = next(line.split() for line in text.splitlines() if line.startswith("experience_share"))
    assert row[-1] == "1.000"
    saved = json.loads((tmp_path / "bandwidth-wire.json").read_text())
    assert saved[0]["kinds"] == json.loads(json.dumps(bw.wire_report(out / "run-0", memory=False)["kinds"]))


@pytest.mark.slow
def test_tensorboard_logs_the_bytes_each_episode_put_on_the_wire(zenoh_run, tmp_path):
    out, _ = zenoh_run
    tensorboard.log_run_dir(out, tmp_path, "agree-rc", [0])
    df = SummaryReader(str(tmp_path)).scalars
    got = df[df["tag"] == tensorboard.BYTES_TAG].sort_values("step")
    sent = Counter()
    for path in (out / "run-0" / wire_count.WIRE_DIR).iterdir():
        for r in wire_count.read(path)["rows"]:
            if r["direction"] == "sent":
                sent[r["episode"]] += r["sealed_bytes"]
    assert got["step"].tolist() == list(range(EPISODES))
    assert got["value"].tolist() == [float(np.float32(sent[e])) for e in range(EPISODES)]
    assert min(got["value"]) > 0 and sent[wire_count.NO_EPISODE] > 0  # Hello/Bye/Shutdown: in no episode
    assert set(df["tag"]) == {*tensorboard.TAGS, tensorboard.BYTES_TAG}


@pytest.mark.parametrize("shared", [True, False])  # counted from two threads (a lock), or from one
def test_counts_are_keyed_by_the_kind_and_episode_in_hand(shared):
    count = wire_count.WireCount(shared=shared)
    msgs = [m.EpisodeStart(episode=7, alpha=0.1, beta=1.0, steps=5), m.Shutdown(reason="x"),
            m.Act(episode=2**33, step=1, module=0, action=4), m.Act(episode=2**33, step=2, module=0, action=1)]
    for msg in msgs:
        count.sent(msg.kind, getattr(msg, "episode", wire_count.NO_EPISODE), len(m.encode(msg)), len(m.encode(msg)) + 41)
    count.received("episode_start", 7, 20, 61)
    count.refused(99)
    act = len(m.encode(msgs[2]))
    assert count.rows() == [
        ["received", wire_count.NO_EPISODE, wire_count.REJECTED, 1, 0, 99],
        ["received", 7, "episode_start", 1, 20, 61],
        ["sent", wire_count.NO_EPISODE, "shutdown", 1, len(m.encode(msgs[1])), len(m.encode(msgs[1])) + 41],
        ["sent", 7, "episode_start", 1, len(m.encode(msgs[0])), len(m.encode(msgs[0])) + 41],
        ["sent", 2**33, "act", 2, 2 * act, 2 * act + 82]]


def _count_episodes(count, episodes: int) -> None:
    """What a module counts in ``episodes`` episodes, with Hellos, refusals and a message three episodes late."""
    count.sent("hello", wire_count.NO_EPISODE, 8, 49)
    for e in range(episodes):
        for step in range(5):
            count.received("observe_all", e, 30 + step, 71 + step)
            count.sent("act", e, 6, 47)
        count.sent("reward_share", e, 15 + e % 3, 56 + e % 3)
        count.received("reward_share", e, 15, 56)
        if e % 7 == 3:
            count.refused(90)
        if e >= 3 and e % 5 == 0:
            count.received("round_tick", e - 3, 5, 46)  # late: its episode is spooled already
    count.sent("bye", wire_count.NO_EPISODE, 30, 71)


@pytest.mark.parametrize("shared", [True, False])
def test_past_episodes_leave_memory_and_the_file_is_the_same_byte_for_byte(tmp_path, shared):
    memory, spooled = wire_count.WireCount(), wire_count.WireCount(shared=shared)
    spooled.spool_to(tmp_path / "module-1.rows")
    _count_episodes(memory, 60)
    _count_episodes(spooled, 60)
    assert spooled.rows() == memory.rows()
    assert memory.write(tmp_path / "a" / "module-1.json", process="module-1", module=1)
    assert spooled.write(tmp_path / "b" / "module-1.json", process="module-1", module=1)
    assert (tmp_path / "b" / "module-1.json").read_bytes() == (tmp_path / "a" / "module-1.json").read_bytes()
    assert not (tmp_path / "module-1.rows").exists()
    doc = wire_count.read(tmp_path / "b" / "module-1.json")
    assert sum(r["messages"] for r in doc["rows"] if r["kind"] == "act") == 300
    assert doc["rows"] == [dict(zip(wire_count.COLUMNS, r)) for r in sorted(memory.rows())]


def test_what_a_count_holds_does_not_grow_with_the_episodes(tmp_path):
    held = []
    for episodes in (50, 500):
        count = wire_count.WireCount()
        count.spool_to(tmp_path / f"{episodes}.rows")
        _count_episodes(count, episodes)
        held.append(count.held())
    unspooled = wire_count.WireCount()
    _count_episodes(unspooled, 500)
    # The in-memory tallies are those of the last LAG + 1 episodes, the late ones of the last episodes and the
    # episode-less ones: the same after 50 episodes as after 500 (without a spool: every one of them).
    assert held[0] == held[1] < 30 < unspooled.held()


def test_a_directory_without_counts_is_one_line_exit_2(tmp_path, capsys):
    code = main(["bandwidth", "--run", str(tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no wire counts" in err


def test_a_count_that_cannot_be_written_is_a_warning_not_an_error(tmp_path, caplog):
    count = wire_count.WireCount()
    count.sent("shutdown", wire_count.NO_EPISODE, len(m.encode(m.Shutdown(reason="x"))), 60)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert count.write(blocker / "wire" / "coordinator.json", process="coordinator") is False
    assert "could not write the wire counts" in caplog.text
    assert count.write(tmp_path / "wire" / "coordinator.json", process="coordinator") is True
    assert wire_count.read(tmp_path / "wire" / "coordinator.json")["rows"] == [
        {"direction": "sent", "episode": wire_count.NO_EPISODE, "kind": "shutdown", "messages": 1,
         "payload_bytes": len(m.encode(m.Shutdown(reason="x"))), "sealed_bytes": 60}]
