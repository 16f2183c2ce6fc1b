"""``dgaps bench zenoh``: the zenoh runtime beside its floor, pattern by pattern, in one run.

Core objects: ``bench_zenoh`` (the table, line by line, and its figures),
``Measured`` (one robot size's dgaps figures, read from two real runs'
``timing.json``, metrics and wire counts), ``floor`` (the same patterns in
plain zenoh-python: ``coordinator/rigs/zenoh_floor.py``, started as a
script), ``sealed_sizes`` and ``adapter_rtt`` (the adapter's own round trip,
two ``coordinator.bench.pingpong`` processes).

For each robot size N it runs, one after the other: agree-rc under the
synchronous schedule (``--episodes`` episodes of T = 50, the exchange capped
at ``--rounds`` rounds), dgaps under the sequential schedule, and the floor
with N peers on the robot's own face graph (its initial configuration),
sent the byte sizes the two runs really put on the wire (their
``run-<r>/wire/`` counts: ObserveAll, Act, Observe, ExperienceShare, sealed)
and the sequential run's re-asks per step. It says one row per pattern:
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

With ``--against TREE`` (``coordinator.bench.against``) the other
checkout's own ``dgaps bench zenoh`` runs after each of this one's,
``--repeat`` times, and each pattern's median ratio to its floor is set
beside the other's.

Numbers, not assertions: the machine is shared, so compare rows of one
run. The launcher is imported when the benchmark runs.
"""

import dataclasses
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from coordinator.bench import STEPS, pingpong
from coordinator.bench.against import Tree, median, runs_and_medians
from coordinator.errors import UserError
from scenarios.conditions import ConditionName as C
from scenarios.loader import load, replace, resized

LOADED_STOP_TIMEOUT = 30.0
"""Seconds each process of a dgaps run may take to exit at its end (16-31 processes exiting at once on a
loaded machine can outlast the launcher's default)."""
FLOOR_DEADLINE = 600.0
"""Seconds the floor's hub and peers may take before they give up (their watchdogs)."""


def adapter_rtt(pings: int) -> tuple[float, float]:
    """Median and p99 round trip (us) between two processes through protocol.transport_zenoh."""
    from protocol.transport_zenoh import SMALL_RUNTIME, free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    env = {**SMALL_RUNTIME, **os.environ}
    ping = subprocess.Popen(pingpong.command("ping", endpoint, pings), stdout=subprocess.PIPE, text=True, env=env)
    pong = None
    try:
        time.sleep(0.3)
        pong = subprocess.Popen(pingpong.command("pong", endpoint, 0), env=env)
        out, _ = ping.communicate(timeout=pingpong.PING_TIMEOUT)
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


def sealed_sizes(run_dir: Path) -> dict[str, float]:
    """Mean sealed bytes per put, by kind, over every process of a run."""
    from coordinator.analysis.bandwidth import read_wire, wire_by_kind

    rows = itertools.chain.from_iterable(read_wire(run_dir)["processes"].values())
    return {k: sealed / n for k, (n, _, sealed) in wire_by_kind(rows, "sent").items() if n}


def _measure(base, n: int, episodes: int, rounds: int, tmp: Path) -> Measured:
    from coordinator.processes.launcher import LaunchOptions, launch_run
    from coordinator.processes.process_stats import ModuleSampler
    from coordinator.results import read_metrics
    from protocol.keys import new_run_id

    s = replace(resized(base, n), "episode", episodes=episodes, steps=STEPS)
    runs = {}
    memory = {}
    for name, condition, schedule in (("sync", C.AGREE_RC, "synchronous"), ("seq", C.DGAPS, "sequential")):
        sc = replace(s, "episode", schedule=schedule)
        if condition == C.AGREE_RC:
            sc = replace(sc, "agreement", max_rounds=rounds)
        out = tmp / f"{n}-{name}"
        sampler = ModuleSampler(new_run_id())
        res = launch_run(sc, condition, seed=0, run=0, out=out, progress=sampler,
                         options=LaunchOptions(stop_timeout=LOADED_STOP_TIMEOUT, run_id=sampler.run_id))
        memory[condition] = sampler.summary()
        runs[name] = (res.timing, read_metrics(out / "run-0" / "metrics.csv")["rounds"], sealed_sizes(out / "run-0"))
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


def _patterns(m: Measured, f: dict) -> dict:
    """Each pattern's row: its label, dgaps's figure, the floor's, the unit and their ratio."""
    share = m.sizes["experience_share"]
    rows = {}
    for key, label, ours, theirs, unit in (
            ("synchronous_step", "synchronous step, median", m.sync_step_ms, f["step_ms"], "ms"),
            ("sequential_step", f"sequential step, mean ({m.reasks:.2f} re-asks)", m.seq_step_ms,
             f["sequential_ms"], "ms"),
            ("exchange_round", f"exchange round ({share / 1e3:.1f} kB shares, {m.rounds:.0f} rounds)", m.round_ms,
             f["round_ms"], "ms"),
            ("startup", "start-up until every Hello", m.startup_s, f["startup_s"], "s")):
        rows[key] = {"label": label, "dgaps": ours, "floor": theirs, "unit": unit, "ratio": ours / theirs}
    return rows


def _memory_lines(m: Measured) -> list[str]:
    """Each condition's module processes (median, each at its largest) and how many this machine's memory holds."""
    from coordinator.processes import process_stats

    total = process_stats.memory_total_mb()
    return [f"module process ({condition}, {m.modules} modules): RSS {mem.rss_mb:.1f} MB (largest "
            f"{mem.rss_max_mb:.1f}), PSS {mem.pss_mb:.1f} MB, threads {mem.threads} (largest {mem.threads_max}); "
            f"this machine's {total / 1024:.0f} GiB hold about {process_stats.capacity(mem, total)} such modules"
            for condition, mem in m.memory.items() if mem is not None]


def bench_zenoh(name: str, *, sizes: list[int], episodes: int, rounds: int, floor_steps: int, pings: int,
                against: Path | None = None, repeat: int = 1, say: Callable[[str], None] = print,
                note: Callable[[str], None] = print) -> dict:
    """The runtime beside its floor at every robot size, saying the table line by line; returns the figures.

    repeat: runs (with against: of this checkout and that one, in turn), then each pattern's medians."""
    other = None if against is None else Tree.at(against)  # refused before any work

    def ours() -> dict:
        return _bench_once(name, sizes, episodes, rounds, floor_steps, pings, say)

    if other is None and repeat == 1:
        return ours()
    args = [name, *itertools.chain.from_iterable(("--modules", str(n)) for n in sizes), "--episodes", str(episodes),
            "--rounds", str(rounds), "--floor-steps", str(floor_steps), "--pings", str(pings)]
    done = runs_and_medians(ours, other, "zenoh", args, repeat, _medians, note)
    _say_medians(done["medians"], repeat, against, say)
    return {"scenario": done["runs"]["this"][0]["scenario"], "episodes": episodes, "rounds": rounds, "floor_steps": floor_steps, "repeat": repeat,
            "against": None if against is None else str(against), **done}


def _medians(runs: list[dict]) -> dict:
    """N -> pattern -> the median over runs of dgaps's figure, the floor's and their ratio."""
    return {n: {key: {what: median(r["modules"][n]["patterns"][key][what] for r in runs)
                      for what in ("dgaps", "floor", "ratio")}
                for key in runs[0]["modules"][n]["patterns"]}
            for n in runs[0]["modules"]}


def _say_medians(medians: dict, repeat: int, against: Path | None, say: Callable[[str], None]) -> None:
    mine, theirs = medians["this"], medians["other"]
    say(f"median of {repeat} run(s), ratio to the floor" + (f"; beside {against}, in turn" if theirs else ""))
    say(f"{'pattern':<20} {'N':>3} {'ratio':>7}" + (f" {'other':>7} {'other/this':>11}" if theirs else ""))
    for n, patterns in mine.items():
        for key, p in patterns.items():
            line = f"{key:<20} {n:>3} {p['ratio']:7.2f}"
            if theirs:
                q = theirs[n][key]
                line += f" {q['ratio']:7.2f} {q['ratio'] / p['ratio']:11.2f}"
            say(line)


def _bench_once(name: str, sizes: list[int], episodes: int, rounds: int, floor_steps: int, pings: int,
                say: Callable[[str], None]) -> dict:
    """One run of every robot size beside its floor, the table said line by line; the figures."""
    base = load(name)
    median, p99 = adapter_rtt(pings)
    say(f"round trip between two processes through protocol.transport_zenoh: median {median:.0f} us, p99 {p99:.0f} us")
    say(f"{'pattern':<44} {'N':>3} {'dgaps':>9} {'floor':>9} {'ratio':>6}")
    measured, figures = [], {}
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-") as tmp:
        for n in sizes:
            m = _measure(base, n, episodes, rounds, Path(tmp))
            rows = _patterns(m, floor(n, base.robot.width, m.sizes, m.reasks, floor_steps, rounds))
            for r in rows.values():
                say(f"{r['label']:<44} {n:>3} {r['dgaps']:7.2f}{r['unit']:>2} {r['floor']:7.2f}{r['unit']:>2} "
                    f"{r['ratio']:6.2f}")
            measured.append(m)
            figures[str(n)] = {"patterns": rows, "sizes": m.sizes, "reasks_per_step": m.reasks,
                               "rounds_per_episode": m.rounds,
                               "memory": {c: None if mem is None else dataclasses.asdict(mem)
                                          for c, mem in m.memory.items()}}
    say("dgaps: the runtime (two runs per N: agree-rc synchronous, dgaps sequential); floor: "
        "coordinator/rigs/zenoh_floor.py, plain zenoh-python, same processes, same keys and sizes; ratio: dgaps / floor")
    for m in measured:
        for line in _memory_lines(m):
            say(line)
    return {"scenario": base.scenario.name, "episodes": episodes, "rounds": rounds, "floor_steps": floor_steps,
            "adapter_rtt_us": {"median": median, "p99": p99}, "modules": figures}
