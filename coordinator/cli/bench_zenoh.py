"""``dgaps bench-zenoh``: the zenoh runtime beside its floor, pattern by pattern, in one run.

Core objects: ``add_arguments``, ``main``, ``Measured`` (one robot size's
dgaps figures, read from two real runs' ``timing.json``, metrics and wire
counts), ``floor`` (the same patterns in plain zenoh-python:
``coordinator/rigs/zenoh_floor.py``, started as a script) and ``pingpong`` (one side
of the adapter's round trip; ``python -m coordinator.cli.bench_zenoh
ping|pong ENDPOINT COUNT [router]``, ``router``: both sides connect to a
router there, as ``dgaps bench-hosts`` measures a host link).

For each robot size N it runs, one after the other: agree-rc under the
synchronous schedule (``--episodes`` episodes of T = 50, the exchange capped
at ``--rounds`` rounds), dgaps under the sequential schedule, and the floor
with N peers on the robot's own face graph (its initial configuration),
sent the byte sizes the two runs really put on the wire (their
``run-<r>/wire/`` counts: ObserveAll, Act, Observe, ExperienceShare, sealed)
and the sequential run's re-asks per step. It prints one row per pattern:
dgaps's figure, the floor's and their ratio:

- synchronous step: the coordinator's median step (ObserveAll out, N Acts);
- sequential step: the mean step, re-asks included (the floor spreads the
  same mean number of re-asks over its steps);
- exchange round: agree-rc's episode mean minus T mean steps, over its mean
  rounds (the episode's end is in it: a fraction of a round), beside the
  floor's round paced by the shares alone;
- start-up: until every module said Hello, from the modules' spawning.

After the table, per robot size and condition: its module processes' RSS,
PSS and threads (median, each process at its largest, sampled after every
episode; ``coordinator.processes.process_stats``) and how many such modules
this machine's memory holds.

Numbers, not assertions: the machine is shared, so compare rows of one
run. The launcher is imported when the command runs.
"""

import argparse
import importlib.util
import itertools
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator.cli.errors import UserError
from scenarios.loader import load, replace, resized

PING_KEY = "dgaps/bench/{role}"
STOP_TIMEOUT = 30.0
"""Seconds each process of a dgaps run may take to exit at its end (16-31 processes exiting at once on a
loaded machine can outlast the launcher's default)."""
FLOOR_DEADLINE = 600.0
"""Seconds the floor's hub and peers may take before they give up (their watchdogs)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--modules", type=int, action="append", metavar="N", help="robot sizes; repeatable (default: 6 15 30)")
    p.add_argument("--episodes", type=int, default=3, metavar="E", help="episodes of each dgaps run (default: 3)")
    p.add_argument("--rounds", type=int, default=30, metavar="K",
                   help="agree-rc's exchange capped at K rounds an episode (default: 30)")
    p.add_argument("--floor-steps", type=int, default=200, metavar="S",
                   help="timed steps of each floor step pattern (default: 200)")
    p.add_argument("--pings", type=int, default=1000, metavar="K",
                   help="adapter ping-pong round trips timed (default: 1000)")


def pingpong(role: str, endpoint: str, count: int, through_router: bool = False) -> int:
    """One side of the floor: 'ping' listens (or, through_router, both connect to a router at endpoint),
    times count round trips and prints median and p99 (us)."""
    from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport

    me, other = ("ping", "pong") if role == "ping" else ("pong", "ping")
    listening = role == "ping" and not through_router
    options = ZenohOptions(listen=(endpoint,)) if listening else ZenohOptions(connect=(endpoint,))
    t = ZenohTransport(options, PING_KEY.format(role=me))
    key = PING_KEY.format(role=other)
    payload = bytes(64)
    try:
        if role == "pong":
            while True:
                event = t.recv(30.0)
                if event is None:
                    return 1
                if isinstance(event, Delivery):
                    if event.payload == b"stop":
                        return 0
                    t.send(key, event.payload)
        # Wait for the other side: ask until it answers.
        deadline = time.monotonic() + 30
        while not isinstance(t.recv(0.05), Delivery):
            if time.monotonic() > deadline:
                return 1
            t.send(key, payload)
        while t.recv(0.2) is not None:
            pass
        times = []
        for _ in range(count + 100):
            t0 = time.perf_counter()
            t.send(key, payload)
            while not isinstance(t.recv(5.0), Delivery):
                pass
            times.append(time.perf_counter() - t0)
        t.send(key, b"stop")
        times = sorted(times[100:])
        print(f"{times[len(times) // 2] * 1e6:.1f} {times[int(len(times) * 0.99)] * 1e6:.1f}", flush=True)
        return 0
    finally:
        t.close()


def _adapter_rtt(pings: int) -> tuple[float, float]:
    """Median and p99 round trip (us) between two processes through protocol.transport_zenoh."""
    from protocol.transport_zenoh import SMALL_RUNTIME, free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    env = {**SMALL_RUNTIME, **os.environ}
    me = [sys.executable, "-m", "coordinator.cli.bench_zenoh"]
    ping = subprocess.Popen([*me, "ping", endpoint, str(pings)], stdout=subprocess.PIPE, text=True, env=env)
    pong = None
    try:
        time.sleep(0.3)
        pong = subprocess.Popen([*me, "pong", endpoint, "0"], env=env)
        out, _ = ping.communicate(timeout=120)
        median, p99 = (float(v) for v in out.split())
        return median, p99
    finally:
        for p in (ping, pong):
            if p is not None and p.poll() is None:
                p.kill()
            if p is not None:
                p.wait(10)


@dataclass(frozen=True, slots=True)
class Measured:
    """One robot size's dgaps figures and the wire sizes its runs used."""

    modules: int
    """N."""
    sync_step_ms: float
    """Median synchronous step (agree-rc run)."""
    seq_step_ms: float
    """Mean sequential step (dgaps run), re-asks included."""
    reasks: float
    """Re-asks per sequential step."""
    round_ms: float
    """agree-rc's time per exchange round."""
    rounds: float
    """agree-rc's mean rounds per episode."""
    startup_s: float
    """Mean of the two runs' start-up (until every Hello)."""
    sizes: dict
    """Sealed bytes per message by kind, from the wire counts (observe_all, act, observe, experience_share)."""
    memory: dict
    """condition -> its module processes' memory and threads (coordinator.processes.process_stats.Summary)."""


def _sealed_sizes(run_dir: Path) -> dict[str, float]:
    """Mean sealed bytes per put, by kind, over every process of a run."""
    from coordinator.analysis.bandwidth import read_wire, wire_by_kind

    rows = itertools.chain.from_iterable(read_wire(run_dir)["processes"].values())
    return {k: sealed / n for k, (n, _, sealed) in wire_by_kind(rows, "sent").items() if n}


def _measure(base, n: int, episodes: int, rounds: int, tmp: Path) -> Measured:
    from coordinator.results import read_metrics
    from coordinator.processes.launcher import LaunchOptions, launch_run
    from coordinator.processes.process_stats import ModuleSampler
    from protocol.keys import new_run_id

    s = replace(resized(base, n), "episode", episodes=episodes, steps=50)
    runs = {}
    memory = {}
    for name, condition, schedule in (("sync", "agree-rc", "synchronous"), ("seq", "dgaps", "sequential")):
        sc = replace(s, "episode", schedule=schedule)
        if condition == "agree-rc":
            sc = replace(sc, "agreement", max_rounds=rounds)
        out = tmp / f"{n}-{name}"
        sampler = ModuleSampler(new_run_id())
        res = launch_run(sc, condition, seed=0, run=0, out=out, progress=sampler,
                         options=LaunchOptions(stop_timeout=STOP_TIMEOUT, run_id=sampler.run_id))
        memory[condition] = sampler.summary()
        runs[name] = (res.timing, read_metrics(out / "run-0" / "metrics.csv")["rounds"], _sealed_sizes(out / "run-0"))
    sync, sync_rounds, sync_sizes = runs["sync"]
    seq, _, seq_sizes = runs["seq"]
    mean_rounds = statistics.mean(sync_rounds)
    steps = sync["steps"]
    return Measured(
        modules=n, sync_step_ms=sync["step_ms_median"], seq_step_ms=seq["step_ms_mean"],
        reasks=seq["reasks_per_step"],
        round_ms=(sync["episode_ms_mean"] - steps * sync["step_ms_mean"]) / mean_rounds if mean_rounds else math.nan,
        rounds=mean_rounds, startup_s=(sync["startup_s"] + seq["startup_s"]) / 2,
        sizes={**seq_sizes, **sync_sizes}, memory=memory)


def floor(n: int, width: int, sizes: dict, reasks: float, steps: int, rounds: int, exchanges: int = 3) -> dict:
    """The floor's figures for N modules (coordinator/rigs/zenoh_floor.py hub), on the robot's initial face graph.

    sizes: sealed bytes by kind (observe_all, act, observe, experience_share); reasks: per sequential step."""
    from coordinator.physics.lattice import Lattice, initial_cells
    from protocol.transport_zenoh import SMALL_RUNTIME, free_loopback_endpoint

    lattice = Lattice(initial_cells(n, width))
    graph = ";".join(",".join(map(str, lattice.neighbours(i))) for i in range(n))
    script = importlib.util.find_spec("coordinator.rigs.zenoh_floor").origin
    sz = {k: str(round(v)) for k, v in sizes.items()}
    cmd = [sys.executable, script, "hub", "--listen", free_loopback_endpoint(), "--graph", graph,
           "--steps", str(steps), "--reasks", repr(reasks), "--rounds", str(rounds), "--exchanges", str(exchanges),
           "--step-bytes", sz["observe_all"], "--reply-bytes", sz["act"], "--reask-bytes", sz.get("observe", "0"),
           "--share-bytes", sz["experience_share"], "--deadline", str(FLOOR_DEADLINE)]
    try:
        done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, env={**SMALL_RUNTIME, **os.environ},
                              timeout=FLOOR_DEADLINE + 30)
    except subprocess.TimeoutExpired:
        raise UserError(f"the {n}-module floor did not finish in {FLOOR_DEADLINE + 30:g} s") from None
    if done.returncode != 0:
        raise UserError(f"the {n}-module floor exited with status {done.returncode}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(args) -> int:
    sizes = args.modules or [6, 15, 30]
    for n in sizes:
        if n < 2:
            raise UserError(f"--modules must be at least 2, got {n}")
    for flag, v in (("--episodes", args.episodes), ("--rounds", args.rounds), ("--floor-steps", args.floor_steps),
                    ("--pings", args.pings)):
        if v < 1:
            raise UserError(f"{flag} must be at least 1, got {v}")
    base = load(args.scenario)
    median, p99 = _adapter_rtt(args.pings)
    print(f"round trip between two processes through protocol.transport_zenoh: median {median:.0f} us, p99 {p99:.0f} us")
    print(f"{'pattern':<44} {'N':>3} {'dgaps':>9} {'floor':>9} {'ratio':>6}")
    measured = []
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-") as tmp:
        for n in sizes:
            m = _measure(base, n, args.episodes, args.rounds, Path(tmp))
            f = floor(n, base.robot.width, m.sizes, m.reasks, args.floor_steps, args.rounds)
            share = m.sizes["experience_share"]
            for label, ours, theirs, unit in (
                    ("synchronous step, median", m.sync_step_ms, f["step_ms"], "ms"),
                    (f"sequential step, mean ({m.reasks:.2f} re-asks)", m.seq_step_ms, f["sequential_ms"], "ms"),
                    (f"exchange round ({share / 1e3:.1f} kB shares, {m.rounds:.0f} rounds)", m.round_ms,
                     f["round_ms"], "ms"),
                    ("start-up until every Hello", m.startup_s, f["startup_s"], "s")):
                print(f"{label:<44} {n:>3} {ours:7.2f}{unit:>2} {theirs:7.2f}{unit:>2} {ours / theirs:6.2f}", flush=True)
            measured.append(m)
    print("dgaps: the runtime (two runs per N: agree-rc synchronous, dgaps sequential); floor: coordinator/rigs/zenoh_floor.py, "
          "plain zenoh-python, same processes, same keys and sizes; ratio: dgaps / floor")
    for m in measured:
        _print_memory(m)
    return 0


def _print_memory(m: Measured) -> None:
    """Each condition's module processes (median, each at its largest) and how many this machine's memory holds."""
    from coordinator.processes import process_stats

    total = process_stats.memory_total_mb()
    for condition, mem in m.memory.items():
        if mem is not None:
            print(f"module process ({condition}, {m.modules} modules): RSS {mem.rss_mb:.1f} MB (largest "
                  f"{mem.rss_max_mb:.1f}), PSS {mem.pss_mb:.1f} MB, threads {mem.threads} (largest {mem.threads_max}); "
                  f"this machine's {total / 1024:.0f} GiB hold about {process_stats.capacity(mem, total)} such modules")


if __name__ == "__main__":
    role, endpoint, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    sys.exit(pingpong(role, endpoint, count, through_router=sys.argv[4:] == ["router"]))
