"""The zenoh runtime with real processes on loopback: same run as the local engine, isolation, clean stops.

Every test starts real module and coordinator processes through
``coordinator.processes.launcher`` and checks, afterwards, that none of them is left
(by pid, and by scanning /proc for the test's own output directory on any
command line).
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.engine.local import run_local
from coordinator.processes.launcher import LaunchError, LaunchOptions, launch_run, processes_mentioning, scenario_toml
from coordinator.results import read_metrics
from module_node import checkpoint
from scenarios.loader import load_text

pytestmark = pytest.mark.timeout(240)

N = 6
EPISODES = 20
STEPS = 15
ROUNDS = 12
"""Fewer averaging rounds keep the exchange conditions quick; both engines use the same limit."""
OPTIONS = LaunchOptions(record_actions=True, start_timeout=60.0, reply_timeout=30.0, flood_period=0.1)
"""flood_period (only flood-id has one): its rounds are real time, and a flood delayed past its round (a process
descheduled on a loaded machine for 20 ms, the default round) ends the flood early, so the run leaves the
engine's. 0.1 s rides that out."""


def assert_zenoh_run_is_local(out: Path, scenario, condition: str, seed: int) -> None:
    local = run_local(scenario, condition, seed=seed, record_actions=True)
    # actions, dx, moves; theta (rounds: real time closes the flood's rounds)
    assert_same_run(run_of_dir(out / "run-0"), local, theta_tol=1e-9, ignore=("rounds",))


CONDITIONS = ["dgaps", "central", "dgaps-mean", "agree-end", "agree-rc", "flood-id", "agree-step", "params", "params-agree"]


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
@pytest.mark.parametrize("condition", CONDITIONS)
@pytest.mark.slow
def test_zenoh_run_is_the_local_run(tmp_path, condition, schedule, small, assert_gone):
    scenario = small(EPISODES, STEPS, schedule=schedule, max_rounds=ROUNDS)
    result = launch_run(scenario, condition, seed=11, run=0, out=tmp_path, options=OPTIONS)
    assert_zenoh_run_is_local(tmp_path, scenario, condition, seed=11)
    assert result.timing["episodes"] == EPISODES
    if schedule == "synchronous":
        assert result.timing["reasks_per_step"] == 0
    assert_gone(result.pids, str(tmp_path))


HUB = textwrap.dedent("""
    import sys
    from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport, free_loopback_endpoint
    endpoint = free_loopback_endpoint()
    hub = ZenohTransport(ZenohOptions(listen=(endpoint,)), "dgaps/**")
    print(endpoint, flush=True)
    seen = set()
    stop = sys.stdin.readline
    import threading
    done = threading.Event()
    threading.Thread(target=lambda: (stop(), done.set()), daemon=True).start()
    while not done.is_set():
        event = hub.recv(0.1)
        if isinstance(event, Delivery):
            seen.add(event.key.split("/")[1])
    print(" ".join(sorted(seen)), flush=True)
    hub.close()
""")


@pytest.mark.slow
def test_two_runs_on_one_zenoh_network_do_not_hear_each_other(tmp_path, small, assert_gone):
    # Both runs join one network through a hub peer that hears every dgaps key:
    # only the run ids in the keys keep them apart.
    hub = subprocess.Popen([sys.executable, "-c", HUB], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        endpoint = hub.stdout.readline().strip()
        assert endpoint.startswith("tcp/127.0.0.1:")
        options = LaunchOptions(record_actions=True, connect=(endpoint,), start_timeout=60.0)
        scenario = small(6, STEPS, max_rounds=ROUNDS)
        outcome = {}

        def go(name, seed):
            try:
                outcome[name] = launch_run(scenario, "dgaps", seed=seed, run=0, out=tmp_path / name, options=options)
            except Exception as exc:  # reported below
                outcome[name] = exc

        threads = [threading.Thread(target=go, args=(name, seed)) for name, seed in (("a", 1), ("b", 2))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(200)
        hub.stdin.write("stop\n")
        hub.stdin.flush()
        seen = set(hub.stdout.readline().split())
    finally:
        hub.kill()
        hub.wait(10)
    a, b = outcome["a"], outcome["b"]
    assert not isinstance(a, Exception), a
    assert not isinstance(b, Exception), b
    assert {a.run_id, b.run_id} <= seen  # they really shared the network
    assert a.run_id != b.run_id
    assert_zenoh_run_is_local(tmp_path / "a", scenario, "dgaps", seed=1)
    assert_zenoh_run_is_local(tmp_path / "b", scenario, "dgaps", seed=2)
    assert_gone(a.pids + b.pids, str(tmp_path))


FAILING_MODULE = textwrap.dedent("""
    import os, sys
    args = sys.argv[1:]
    if args[args.index("--module") + 1] == "3":
        sys.exit("module 3 refuses to start")
    os.execv(sys.executable, [sys.executable, "-m", "module_node", *args])
""")


@pytest.mark.slow
def test_a_module_that_fails_to_start_stops_the_whole_run(tmp_path, small, assert_gone):
    wrapper = tmp_path / "wrapper.py"
    wrapper.write_text(FAILING_MODULE)
    options = LaunchOptions(module_command=(sys.executable, str(wrapper)), start_timeout=60.0)
    with pytest.raises(LaunchError, match=r"module 3 exited with status 1") as info:
        launch_run(small(5, STEPS, max_rounds=ROUNDS), "dgaps", seed=0, run=0, out=tmp_path / "out", options=options)
    assert "module 3 refuses to start" in str(info.value)
    assert len(info.value.pids) == 1 + N
    assert_gone(info.value.pids, str(tmp_path))


@pytest.mark.slow
def test_a_module_killed_from_outside_is_lost_and_the_run_finishes(tmp_path, small, assert_gone, out):
    # Not a planned fault: the coordinator sees the token go, the module becomes an
    # inert block (docs/explanation/faults.md) and the launcher only reports the exit.
    marker = f"--run-dir {out / 'run-0'}"
    note = out / "run-0" / "modules" / "module-0.json"

    def kill_module_2():
        deadline = time.monotonic() + 60
        while not note.exists() and time.monotonic() < deadline:
            time.sleep(0.05)  # the first checkpoint: the run is going
        for pid in processes_mentioning(marker):
            if "--module 2 " in Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode():
                os.kill(pid, signal.SIGKILL)

    killer = threading.Thread(target=kill_module_2)
    killer.start()
    try:
        result = launch_run(small(300, STEPS, max_rounds=ROUNDS), "dgaps", seed=0, run=0, out=out,
                            options=LaunchOptions(checkpoint_every=1))
    finally:
        killer.join(70)
    lost = [ev for ev in result.faults["events"] if ev["event"] == "lost"]
    assert [(ev["module"], ev["how"]) for ev in lost] == [(2, "liveliness")]
    assert result.faults["module_exits"] == {"module 2": -9}
    assert result.faults["lost_at_end"] == [2]
    assert len(read_metrics(out / "run-0" / "metrics.csv")["dx"]) == 300
    assert_gone(result.pids, str(tmp_path))


@pytest.mark.slow
def test_ctrl_c_on_dgaps_run_stops_every_child_and_keeps_checkpoints(assert_gone, out, sigint_at_default):
    cmd = [sys.executable, "-m", "coordinator.cli.main", "run", "locomotion-15", "--engine", "zenoh",
           "--modules", str(N), "--episodes", "5000", "--condition", "dgaps", "--checkpoint-every", "3",
           "--out", str(out)]
    launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                                preexec_fn=sigint_at_default)
    note = out / "run-0" / "modules" / "module-0.json"
    try:
        deadline = time.monotonic() + 90
        while not note.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        children = [p for p in processes_mentioning(str(out)) if p != launcher.pid]
        assert len(children) == N + 2  # the coordinator, the fork server, the modules
        launcher.send_signal(signal.SIGINT)
        try:
            rc = launcher.wait(60)
        except subprocess.TimeoutExpired:
            launcher.kill()
            pytest.fail(f"the launcher did not stop within 60 s of SIGINT; its stderr:\n"
                        f"{launcher.communicate(timeout=10)[1].decode(errors='replace')[-3000:]}")
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait(10)
    assert rc == 130, launcher.stderr.read()
    assert_gone(children, str(out))
    # A module that sees the coordinator go before its own signal arrives saves
    # what it has as a new generation; the periodic checkpoint stays beside it.
    done = [json.loads(p.read_text())["episodes_done"] for p in (note, note.with_name("module-0.prev.json"))
            if p.exists()]
    periodic = [d for d in done if d > 0 and d % 3 == 0]
    assert periodic, done
    kept = checkpoint.load(out / "run-0", 0, episodes_done=periodic[0])
    assert kept is not None and kept.theta.shape == (256, 9)
    assert np.load(out / "run-0" / "modules" / "module-0.npy").shape == (256, 9)
    assert not (out / "run-0" / "metrics.csv").exists()  # an interrupted run is not complete


def test_scenario_toml_loads_back_to_the_same_scenario():
    text = textwrap.dedent("""
        [robot]
        modules = 7
        width = 2
        [agreement]
        tolerance = 1e-07
        update = "pairwise"
        [faults]
        loss = 0.25
        [[faults.events]]
        kind = "partition"
        group = [1, 2]
        episode = 3
        [[faults.events]]
        kind = "kill"
        module = 4
    """)
    scenario = load_text(text, "x.toml")
    again = load_text(scenario_toml(scenario), "x.toml")
    assert again == scenario


@pytest.mark.slow
def test_gossip_runs_over_zenoh(tmp_path, small, assert_gone):
    # Asynchronous in real time, so only what precedes the first update is the engine's.
    scenario = small(3, STEPS, schedule="synchronous", max_rounds=ROUNDS, settings=["agreement.gossip_rounds=20"])
    result = launch_run(scenario, "gossip", seed=4, run=0, out=tmp_path, options=OPTIONS)
    local = run_local(scenario, "gossip", seed=4, record_actions=True)
    actions = np.load(tmp_path / "run-0" / "actions.npy")
    metrics = read_metrics(tmp_path / "run-0" / "metrics.csv")
    assert np.array_equal(actions[0], local.actions[0])
    assert metrics["dx"][0] == local.dx[0]
    assert metrics["rounds"].tolist() == [20, 20, 20]
    assert np.isfinite(np.load(tmp_path / "run-0" / "theta.npy")).all()
    assert_gone(result.pids, str(tmp_path))


@pytest.mark.slow
def test_dgaps_run_engine_zenoh_writes_what_the_local_engine_writes(tmp_path, capsys):
    from coordinator.cli.main import main

    common = ["run", "locomotion-15", "--modules", "4", "--episodes", "5", "--runs", "2", "--condition", "dgaps-mean"]
    assert main([*common, "--engine", "zenoh", "--out", str(tmp_path / "z")]) == 0
    err = capsys.readouterr().err  # off a terminal: the estimate after the first episodes, the last progress line
    assert err.count("at that pace the 10 take about") == 1 and "dgaps-mean: 10/10 ep (100 %), smoothed dx " in err
    assert main([*common, "--engine", "local", "--out", str(tmp_path / "l")]) == 0
    assert (tmp_path / "z" / "metrics.csv").read_bytes() == (tmp_path / "l" / "metrics.csv").read_bytes()
    summary = json.loads((tmp_path / "z" / "summary.json").read_text())
    assert summary["engine"] == "zenoh" and len(summary["zenoh"]) == 2
    assert summary["zenoh"][0]["run_id"] != summary["zenoh"][1]["run_id"]
    assert processes_mentioning(str(tmp_path)) == []


@pytest.mark.parametrize("flags, message", [
    (["--connect", "tcp/127.0.0.1:7447"], "--connect needs --engine zenoh"),
    (["--check-sends"], "--check-sends needs --engine zenoh"),
    (["--engine", "zenoh", "--zenoh-config", "/nonexistent.json5"], "no such file"),
    (["--engine", "zenoh", "--checkpoint-every", "-1"], "--checkpoint-every must be non-negative"),
])
def test_bad_zenoh_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    from coordinator.cli.main import main

    assert main(["run", "locomotion-15", "--episodes", "2", "--out", str(tmp_path), *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
