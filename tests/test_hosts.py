"""A run over several hosts: the hosts file, key files and the host agent's core, routers, real network namespaces.

Two ``dgaps router`` processes on loopback meet as routers and stop cleanly
on SIGTERM and on Ctrl-C (SIGINT). The namespace tests (root only; without
root they say why they cannot run) build a bridge and three namespaces with
``coordinator.rigs.hosts_testbed``: host a runs a ``dgaps router``, the
launcher and the coordinator; hosts b and c a router each (connected to a's)
and a ``dgaps host`` agent with modules 0-2 and 3-5 of a 6-module robot.
Every process is started with the commands of docs/how-to/several-hosts.md. They check
that central and agree-rc runs equal the local engine's, and that faults
across hosts (a hang and a kill carried out by the agents, a host cut off
from the bridge and put back, a host agent killed) leave a finished run with
every episode counted once. The testbed removes its namespaces, links and
processes whatever happens, which one test checks by failing inside a
testbed.
"""

import asyncio
import json
import os
import signal
import stat
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.cli.main import main
from coordinator.engine.local import run_local
from coordinator.results import read_metrics
from coordinator.rigs import netns
from coordinator.rigs.delay_line import DelayLine
from coordinator.hosts.host_agent import HostAgentCore, KeepKeys, Signal, Start, StopAll, check_module_flags
from coordinator.hosts.hosts_file import load_hosts, parse_ids
from coordinator.rigs.hosts_testbed import DGAPS, HostsTestbed
from coordinator.rigs.netns import Lines, unavailable
from module_node.config import ModuleSettings
from protocol import messages as m
from protocol import wire_count
from protocol.envelope import HEADER
from protocol.errors import ProtocolError
from protocol.identity import HOSTS_DIR, IDENTITY_DIR, SIGNATURE_BYTES, read_public
from protocol.key_file import read_key, write_new_key
from tests.reference import replay

pytestmark = pytest.mark.timeout(300)

PLACEMENT = {"b": (0, 1, 2), "c": (3, 4, 5)}
STEPS = 15
EPISODES = 4
RUN_TIMEOUT = 150.0


# ---------------------------------------------------------------------------
# Without processes


def test_module_ids_and_the_hosts_file(tmp_path):
    assert parse_ids("0-2,5") == (0, 1, 2, 5) and parse_ids("7") == (7,)
    for bad in ("2-0", "a", "1,1", "0-"):
        with pytest.raises(ValueError):
            parse_ids(bad)
    path = tmp_path / "hosts.toml"
    path.write_text('[coordinator]\nconnect = ["tcp/127.0.0.1:7447"]\n'
                    '[[hosts]]\nname = "b"\nmodules = "0-2"\n[[hosts]]\nname = "c"\nmodules = [3, 4]\n')
    plan = load_hosts(path)
    assert plan.connect == ("tcp/127.0.0.1:7447",)
    assert [plan.host_of(i) for i in range(6)] == ["b", "b", "b", "c", "c", None]
    plan.check(5)
    with pytest.raises(ValueError, match="module 4, the robot has modules 0..3"):
        plan.check(4)
    for text, message in [
        ('[[hosts]]\nname = "b"\nmodules = "0"\n', "[coordinator] with connect"),
        ('[coordinator]\nconnect = ["x"]\n[[hosts]]\nname = "b"\nmodules = "0"\n', "coordinator.connect"),
        ('[coordinator]\nconnect = "tcp/h:1"\n', "at least one [[hosts]]"),
        ('[coordinator]\nconnect = "tcp/h:1"\n[[hosts]]\nname = "B/"\nmodules = "0"\n', "hosts[0].name"),
        ('[coordinator]\nconnect = "tcp/h:1"\n[[hosts]]\nname = "b"\nmodules = "0"\n[[hosts]]\nname = "c"\n'
         'modules = "0"\n', "module 0 is on host 'b' already"),
        ('[coordinator]\nconnect = "tcp/h:1"\nport = 3\n', "coordinator.port: unknown key"),
    ]:
        path.write_text(text)
        with pytest.raises(ValueError, match=message.replace("[", r"\[").replace(".", r"\.")):
            load_hosts(path)


def test_a_key_file_is_new_private_and_checked(tmp_path):
    path = tmp_path / "run.key"
    write_new_key(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(bytes.fromhex(read_key(path))) == 32
    with pytest.raises(FileExistsError):
        write_new_key(path)
    os.chmod(path, 0o640)
    with pytest.raises(ValueError, match="chmod 600"):
        read_key(path)
    path.write_text("not hex")
    os.chmod(path, 0o600)
    with pytest.raises(ValueError, match="hex digits"):
        read_key(path)


def test_the_host_agent_core_does_only_its_own_modules_orders():
    core = HostAgentCore("b", (0, 1, 2))
    order = lambda k, action, i, start="": m.HostOrder(host="b", index=k, action=action, module=i,  # noqa: E731
                                                       from_checkpoint=start)
    assert core.handle(order(0, "start", 0)) == [m.HostAck(host="b", index=0, done=False, done_at=0.0,
                                                           reason="no HostRun yet")]
    flags = ["--settings", ModuleSettings(seed=3, run=2, condition="central").to_json()]
    assert core.handle(m.HostRun(host="b", flags=flags)) == [] and core.run == 2
    (start,) = core.handle(order(1, "start", 0, "latest"))
    assert start == Start(1, 0, "latest")
    assert core.done(start, 5.0) == m.HostAck(host="b", index=1, done=True, done_at=5.0, reason="")
    assert core.handle(order(2, "start", 0))[0].reason == "module 0 runs already"
    assert core.handle(order(3, "kill", 4))[0].reason == "module 4 is not on host b"
    assert core.handle(order(4, "kill", 1))[0].reason == "no process of module 1"
    (stop,) = core.handle(order(5, "stop", 0))
    assert stop == Signal(5, 0, signal.SIGSTOP)
    core.done(stop, 6.0)
    assert core.processes == {0: "stopped"}
    assert core.exited(0, -9) == m.ModuleExit(host="b", module=0, status=-9) and core.processes == {}
    assert core.handle(order(6, "cont", 0)) == [Start(6, 0, "latest")]  # no process left: a restart
    with pytest.raises(ProtocolError):
        core.handle(m.HostRun(host="c", flags=flags))
    assert core.handle(m.Shutdown(reason="over")) == [StopAll("over")]
    refused = HostAgentCore("b", (0,)).handle(m.HostRun(host="b", flags=[*flags, "--run-dir", "/etc"]))
    assert isinstance(refused[0], StopAll) and "--run-dir is the host agent's to set" in refused[0].reason
    with pytest.raises(ValueError, match="condition"):
        check_module_flags(["--settings", json.dumps({"seed": 1, "condition": "nonsense"})])


def test_a_signing_host_agent_says_its_public_keys_and_keeps_the_runs_table_before_any_start():
    mine = {0: b"\x01" * 32, 1: b"\x02" * 32}
    core = HostAgentCore("b", (0, 1), public=mine)
    keys, hello = core.hellos(4242)
    assert keys == m.HostKeys(host="b", keys=mine) and hello == m.HostHello(host="b", modules=[0, 1], pid=4242)
    flags = ["--settings", ModuleSettings(seed=3, run=2, condition="central").to_json()]
    table = {-1: b"\x03" * 32, **mine, 2: b"\x04" * 32}
    assert core.handle(m.RunKeys(host="b", keys=table)) == []
    assert core.handle(m.HostRun(host="b", flags=flags)) == [KeepKeys(table)] and core.run == 2
    assert core.handle(m.HostRun(host="b", flags=flags)) == []  # told again (a Hello raced): kept once
    # A launcher that does not sign, or gives this host's modules other keys, stops the agent by name.
    (stop,) = HostAgentCore("b", (0, 1), public=mine).handle(m.HostRun(host="b", flags=flags))
    assert isinstance(stop, StopAll) and "the run is not signed" in stop.reason
    (stop,) = HostAgentCore("b", (0, 1), public=mine).handle(m.RunKeys(host="b", keys={**table, 1: b"\x05" * 32}))
    assert isinstance(stop, StopAll) and "other public keys" in stop.reason
    (stop,) = HostAgentCore("b", (0, 1)).handle(m.RunKeys(host="b", keys=table))
    assert isinstance(stop, StopAll) and "start dgaps host with --sign" in stop.reason
    assert HostAgentCore("b", (0, 1)).hellos(7) == [m.HostHello(host="b", modules=[0, 1], pid=7)]


@pytest.mark.slow
def test_a_delay_line_holds_every_byte_back_by_its_latency_each_way_and_keeps_the_stream_whole():
    async def go():
        async def echo(reader, writer):
            while data := await reader.read(1 << 16):
                writer.write(data)
                await writer.drain()
            writer.close()

        target = await asyncio.start_server(echo, "127.0.0.1", 0)
        line = DelayLine(("127.0.0.1", 0), target.sockets[0].getsockname()[:2], latency_ms=30.0)
        relay = await asyncio.start_server(line._relay, "127.0.0.1", 0)
        reader, writer = await asyncio.open_connection(*relay.sockets[0].getsockname()[:2])
        payload = os.urandom(300_000)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        writer.write(payload)
        got = await asyncio.wait_for(reader.readexactly(len(payload)), 30.0)
        elapsed = loop.time() - t0
        writer.close()
        for server in (relay, target):
            server.close()
        return got == payload, elapsed

    whole, elapsed = asyncio.run(go())
    assert whole
    assert elapsed >= 0.060  # 30 ms there, 30 ms back, never less


@pytest.mark.parametrize("argv, message", [
    (["run", "locomotion-15", "--episodes", "2", "--engine", "zenoh", "--hosts", "/nonexistent.toml", "--run-id", "r1"], "No such file"),
    (["run", "locomotion-15", "--episodes", "2", "--hosts", "HOSTS"], "--hosts needs --engine zenoh"),
    (["run", "locomotion-15", "--episodes", "2", "--engine", "zenoh", "--hosts", "HOSTS", "--key-file", "KEY"], "needs --run-id"),
    (["run", "locomotion-15", "--episodes", "2", "--engine", "zenoh", "--hosts", "HOSTS", "--run-id", "r1"], "needs the run key"),
    (["run", "locomotion-15", "--episodes", "2", "--engine", "zenoh", "--hosts", "HOSTS", "--run-id", "r1", "--key-file", "KEY",
      "--connect", "tcp/127.0.0.1:1"], "--connect cannot be combined with --hosts"),
    (["host", "--run-id", "r1", "--name", "b", "--modules", "0-2", "--connect", "tcp/127.0.0.1:1", "--out", "OUT"],
     "no run key"),
    (["host", "--run-id", "r1", "--name", "B", "--modules", "0-2", "--connect", "tcp/127.0.0.1:1", "--out", "OUT",
      "--key-file", "KEY"], "--name 'B'"),
    (["host", "--run-id", "r1", "--name", "b", "--modules", "2-0", "--connect", "tcp/127.0.0.1:1", "--out", "OUT",
      "--key-file", "KEY"], "is not an increasing range"),
    pytest.param(["router", "--listen", "tcp/203.0.113.9:0"], "cannot listen on tcp/203.0.113.9:0",
                 marks=pytest.mark.slow),  # it opens a zenoh session
    (["key", "KEY"], "exists"),
])
def test_bad_host_flags_are_one_line_errors(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.delenv("DGAPS_RUN_KEY", raising=False)
    hosts, key = tmp_path / "hosts.toml", tmp_path / "run.key"
    hosts.write_text('[coordinator]\nconnect = ["tcp/127.0.0.1:7447"]\n[[hosts]]\nname = "b"\nmodules = "0-2"\n')
    write_new_key(key)
    names = {"HOSTS": str(hosts), "KEY": str(key), "OUT": str(tmp_path / "out")}
    assert main([names.get(a, a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------
# Routers on loopback


def _router(*args: str) -> tuple[subprocess.Popen, Lines]:
    """dgaps router with args, SIGINT at its default as in a terminal's foreground (a shell's background job
    would inherit it ignored); stdout and stderr as lines."""
    proc = subprocess.Popen([*DGAPS, "router", *args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, Lines(proc.stdout)


@pytest.mark.slow
def test_two_routers_meet_as_routers_and_stop_cleanly_on_sigterm_and_on_ctrl_c():
    procs = []
    try:
        first, first_lines = _router("--listen", "tcp/127.0.0.1:0")
        procs.append(first)
        endpoint = first_lines.wait_for(lambda line: line.startswith("listening "), 60.0).split()[1]
        second, second_lines = _router("--listen", "tcp/127.0.0.1:0", "--connect", endpoint)
        procs.append(second)
        zids = [lines.wait_for(lambda line: line.startswith("router "), 60.0).split()[1]
                for lines in (first_lines, second_lines)]
        # Each lists the other among its routers: both sessions are in router mode (a peer would not be listed).
        assert first_lines.wait_for(lambda line: line.startswith("routers "), 60.0) == f"routers {zids[1]}"
        assert second_lines.wait_for(lambda line: line.startswith("routers "), 60.0) == f"routers {zids[0]}"
        for proc, lines, sig in ((second, second_lines, signal.SIGTERM), (first, first_lines, signal.SIGINT)):
            proc.send_signal(sig)
            assert proc.wait(10.0) == 0, f"{sig.name}: {lines.seen[-5:]}"
            lines.wait_for(lambda line: line == "stopped", 10.0)
            assert lines.seen[-1] == "stopped" and not any("error" in line for line in lines.seen)
    finally:
        for proc in procs:
            netns.Testbed.stop(proc)


# ---------------------------------------------------------------------------
# Network namespaces


def _need_namespaces() -> None:
    why = unavailable()
    if why is not None:
        pytest.fail(f"cannot test several hosts here: {why}")


def _running(pid: int) -> bool:
    """Whether pid is a process that has not ended (a zombie has)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.slow
def test_a_testbed_removes_its_namespaces_links_and_processes_when_what_runs_in_it_fails():
    _need_namespaces()
    with pytest.raises(RuntimeError, match="what runs in the testbed failed"):
        with netns.Testbed(("a", "b", "c")) as net:
            for label in ("b", "c"):  # a process and a child of its own, as a host agent and a module
                net.start(label, ["sh", "-c", "sleep 300 & exec sleep 300"])
            _wait("the processes in b and c", lambda: all(len(net.leftovers(h)) == 2 for h in ("b", "c")), 30.0)
            pids = net.leftovers("b") + net.leftovers("c")
            raise RuntimeError("what runs in the testbed failed")
    namespaces = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=30).stdout
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, timeout=30).stdout
    assert not any(h.netns in namespaces for h in net.hosts.values())
    assert net.suffix not in links
    assert not any(_running(pid) for pid in pids)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    _need_namespaces()
    with HostsTestbed(tmp_path_factory.mktemp("hosts"), PLACEMENT) as testbed:
        print("\nhosts: " + "; ".join(
            f"{h.label} {h.netns} {h.address}: "
            + ("bridge, router, coordinator" if h.label == "a" else
               f"router, host agent, modules {','.join(map(str, PLACEMENT[h.label]))}")
            for h in testbed.net.hosts.values()))
        yield testbed
        for label in testbed.net.hosts:  # only the routers are left between runs
            assert testbed.net.leftovers(label) == [testbed.routers[label].pid]
    assert not any(testbed.net.first.netns in line for line in os.popen("ip netns list"))


def run_args(condition_args: list[str], episodes: int = EPISODES) -> list[str]:
    return ["locomotion-15", "--modules", "6", "--episodes", str(episodes), "--set", f"episode.steps={STEPS}",
            "--set", "agreement.max_rounds=12", "--record-actions", *condition_args]


@pytest.mark.parametrize("condition", ["central", "agree-rc"])
@pytest.mark.slow
def test_a_run_over_three_namespace_hosts_is_the_local_run(hosts, tmp_path, condition, small):
    t0 = time.perf_counter()
    run = hosts.launch(tmp_path / "out", run_args(["--condition", condition]))
    assert run.finish(RUN_TIMEOUT) == 0, (tmp_path / "out" / "run-0" / "logs" / "coordinator.log").read_text()[-2000:]
    local = run_local(small(EPISODES, STEPS, max_rounds=12), condition, seed=0, record_actions=True)
    assert_same_run(run_of_dir(tmp_path / "out" / "run-0"), local, theta_tol=1e-9)  # rounds too: equal here
    timing = json.loads((tmp_path / "out" / "run-0" / "timing.json").read_text())
    for host in PLACEMENT:
        assert run.lines[host].seen[-1] == f"host {host} stopped (status 0)"
    print(f"{condition}: {EPISODES} episodes x {STEPS} steps over hosts a, b, c equal the local engine "
          f"(actions, dx, theta to 1e-9); step {timing['step_ms_median']:.2f} ms, episode "
          f"{timing['episode_ms_median']:.0f} ms, run {time.perf_counter() - t0:.1f} s")


@pytest.mark.slow
def test_a_signed_run_over_hosts_is_the_local_run_and_no_private_key_leaves_its_host(hosts, tmp_path, small):
    out = tmp_path / "out"
    run = hosts.launch(out, run_args(["--condition", "agree-rc", "--sign"]), {h: ("--sign",) for h in PLACEMENT})
    assert run.finish(RUN_TIMEOUT) == 0, (out / "run-0" / "logs" / "coordinator.log").read_text()[-2000:]
    local = run_local(small(EPISODES, STEPS, max_rounds=12), "agree-rc", seed=0, record_actions=True)
    assert_same_run(run_of_dir(out / "run-0"), local, theta_tol=1e-9)
    keys = out / "run-0" / IDENTITY_DIR
    assert [p.name for p in keys.glob("*.key")] == ["-1.key"]  # the coordinator's: every module is on b or c
    public = read_public(keys)
    assert sorted(public) == [-1, *range(6)] and len(set(public.values())) == 7
    for host, modules in PLACEMENT.items():
        mine = keys / HOSTS_DIR.format(host=host)
        assert sorted(p.name for p in mine.glob("*.key")) == [f"{i}.key" for i in modules]
        assert {stat.S_IMODE(p.stat().st_mode) for p in mine.glob("*.key")} == {0o600}
        assert read_public(mine) == public
    for i in range(6):  # what each module sealed was signed: the signature's bytes on every message
        rows = [r for r in wire_count.read(wire_count.wire_file(out / "run-0", i))["rows"] if r["direction"] == "sent"]
        assert rows and all(r["sealed_bytes"] - r["payload_bytes"] == r["messages"] * (HEADER + SIGNATURE_BYTES)
                            for r in rows)


@pytest.mark.slow
def test_a_host_agent_that_does_not_sign_in_a_signed_run_is_named(hosts, tmp_path):
    out = tmp_path / "out"
    run = hosts.launch(out, run_args(["--condition", "central", "--sign"], episodes=1), {"b": ("--sign",)})
    assert run.finish(RUN_TIMEOUT) != 0
    said = (hosts.tmp / "run.log").read_text()
    assert "host agent 'c' does not sign" in said and "start dgaps host with --sign" in said


def _journal(out: Path) -> list[int]:
    path = out / "run-0" / "episodes.csv"
    return [int(line.split(",")[1]) for line in path.read_text().splitlines()[1:]] if path.exists() else []


def _events(out: Path) -> list[dict]:
    path = out / "run-0" / "faults.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def _wait(what: str, predicate, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.slow
def test_faults_across_hosts_leave_a_finished_run_with_every_episode_once(hosts, tmp_path, small):
    """An agent hangs and continues module 1 and kills and restarts module 4 (the run's fault plan); then host b
    is cut off from the bridge until the coordinator has lost its modules, and put back; then host c's agent is
    killed."""
    episodes = 40
    out = tmp_path / "out"
    args = run_args(["--condition", "dgaps", "--reply-timeout", "1", "--round-timeout", "0.3",
                  "--fault", "hang:module=1,episode=1,step=3,duration=1",
                  "--fault", "kill:module=4,episode=3,step=3,duration=1"], episodes)
    run = hosts.launch(out, args)
    _wait("episode 6", lambda: len(_journal(out)) >= 6)
    hosts.net.cut("b")
    cut_at = time.monotonic()
    _wait("host b's modules to be lost", lambda: {0, 1, 2} <= {
        ev["module"] for ev in _events(out) if ev["event"] == "lost" and ev["episode"] >= 5})
    hosts.net.heal("b")
    cut_s = time.monotonic() - cut_at
    _wait("host b's modules to rejoin", lambda: {0, 1, 2} <= {
        ev["module"] for ev in _events(out) if ev["event"] == "rejoined" and ev["lost_in_episode"] >= 5})
    killed_after = len(_journal(out))
    assert killed_after <= episodes - 4, "the run ended before the agent could be killed mid-run"
    run.agents["c"].kill()
    assert run.finish(RUN_TIMEOUT) == 0
    for line in run.lines["run"].seen[:-1]:
        print("  " + line)
    faults = json.loads((out / "run-0" / "faults.json").read_text())
    events = faults["events"]
    lost = [(ev["module"], ev["how"]) for ev in events if ev["event"] == "lost"]
    # The plan, carried out by the agents: the hang seen by a timeout, the kill by the token; both rejoin.
    assert lost[:2] == [(1, "timeout"), (4, "liveliness")]
    assert [ev["module"] for ev in events if ev["event"] in ("continued", "restarted")] == [1, 4]
    launcher = json.loads((out / "summary.json").read_text())["faults"]["0"]
    assert launcher["restarts"][0]["host"] == "c" and launcher["restarts"][0]["episodes_done"] == 3
    # The cut: b's modules lost by time-out, back once the link is; c's lost with their agent, for good.
    assert sorted(lost[2:5]) == [(0, "timeout"), (1, "timeout"), (2, "timeout")]
    assert sorted(lost[5:]) == [(3, "liveliness"), (4, "liveliness"), (5, "liveliness")]
    assert faults["lost_at_end"] == [3, 4, 5]
    # Every episode once, in the journal and the metrics; the recorded actions replay to the run's dx.
    assert _journal(out) == list(range(episodes))
    metrics = read_metrics(out / "run-0" / "metrics.csv")
    assert metrics["episode"].tolist() == list(range(episodes))
    actions = np.load(out / "run-0" / "actions.npy")
    _, dx = replay(small(episodes, STEPS, max_rounds=12), 0, actions)
    assert np.array_equal(dx, metrics["dx"])
    assert (actions[killed_after + 2:, :, 3:] == -1).all()  # inert blocks after their agent died
    assert hosts.net.leftovers("c") == [hosts.routers["c"].pid]  # the modules died with their agent
    print(f"faults across hosts: {episodes} episodes, each once; host b cut off for {cut_s:.1f} s; host c's agent "
          f"killed after episode {killed_after}")


@pytest.mark.slow
def test_a_run_over_hosts_is_watched_through_the_routers(hosts, tmp_path):
    from coordinator.viz.readback import read
    from coordinator.viz.replay import replay_positions
    from scenarios.loader import load

    out = tmp_path / "out"
    run = hosts.launch(out, run_args(["--condition", "agree-rc", "--rerun-save"]))
    assert run.finish(RUN_TIMEOUT) == 0, (out / "run-0" / "logs" / "observer.log").read_text()[-2000:]
    back = read(out / "run-0" / "recording.rrd")
    scenario = load(out / "run-0" / "scenario.toml")
    frames = STEPS + 1
    for e, positions in enumerate(replay_positions(scenario, 0, 0, np.load(out / "run-0" / "actions.npy"))):
        for t in range(frames):
            assert np.array_equal(back.frames[e * frames + t][1], positions[t]), (e, t)
    assert [back.metrics["dx"][e] for e in range(EPISODES)] == list(read_metrics(out / "run-0" / "metrics.csv")["dx"])
    # The modules on hosts b and c exchange among themselves; the observer on host a counted their bytes.
    assert all(back.metrics["bytes_per_module"][e] > 0 for e in range(EPISODES))
