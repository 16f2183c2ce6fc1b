"""``dgaps bench hosts``: what a host link's latency costs a run over several hosts, in one table.

Core objects: ``bench_hosts`` (the table, row by row, and its figures) and
``RunFailed`` (a run over the testbed did not finish: exit status 1).
Needs root: for each one-way link latency (default 0, 1 and 5 ms) it builds
the namespace testbed of tests/test_hosts.py
(``coordinator.rigs.hosts_testbed``; the coordinator on host a, the modules
split over hosts b and c), with a ``coordinator.rigs.delay_line`` on each
host link, measures the zenoh round trip from host a to host b through the
routers and the link (the floor), and runs ``dgaps`` under both schedules,
``agree-rc`` and ``flood-id`` (the scenario's schedule). It says a row per
run, as it finishes: the coordinator's mean step and episode times
(``timing.json``; means, because the re-asks of the sequential schedule
fall on some steps only), re-asks per step, exchange rounds per episode and
the end of an episode per round. docs/how-to/several-hosts.md gives the model these
numbers fit and what they mean for 1000 modules.
"""

import json
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path

from coordinator.bench import STEPS, pingpong
from coordinator.errors import UserError
from scenarios.conditions import ConditionName as C

ROWS = ((C.DGAPS, "synchronous"), (C.DGAPS, "sequential"), (C.AGREE_RC, None), (C.FLOOD_ID, None))
"""The runs at every latency: condition, schedule (None: the scenario's)."""
LATENCIES_MS = (0.0, 1.0, 5.0)
"""The one-way link latencies measured unless others are asked for."""
RUN_TIMEOUT = 1800.0
"""Seconds one run over the testbed may take."""
LOG_TAIL_CHARS = 1500
"""How much of a failed run's coordinator log is quoted."""


class RunFailed(RuntimeError):
    """A run over the testbed failed; the message quotes the end of its coordinator's log."""


def _floor(testbed, pings: int) -> float:
    """Median zenoh round trip (ms) between host a and host b, each through its own router."""
    from coordinator.rigs.hosts_testbed import LOCAL_ROUTER
    from coordinator.rigs.netns import Lines, Testbed

    ping = testbed.net.start("a", pingpong.command("ping", LOCAL_ROUTER, pings, through_router=True))
    pong = testbed.net.start("b", pingpong.command("pong", LOCAL_ROUTER, 0, through_router=True))
    try:
        line = Lines(ping.stdout).wait_for(lambda text: len(text.split()) == 2, pingpong.PING_TIMEOUT)
        return float(line.split()[0]) / 1e3
    finally:
        Testbed.stop(ping)
        Testbed.stop(pong)


def _row(out: Path, ms: float, floor: float, condition: str, schedule: str) -> dict:
    """One finished run's figures, from its timing.json and metrics."""
    from coordinator.results import read_metrics

    tm = json.loads((out / "run-0" / "timing.json").read_text())
    rounds = statistics.median(read_metrics(out / "run-0" / "metrics.csv")["rounds"])
    step, episode = tm["step_ms_mean"], tm["episode_ms_mean"]
    return {"latency_ms": ms, "floor_rtt_ms": floor, "condition": condition, "schedule": schedule, "step_ms": step,
            "episode_ms": episode, "reasks_per_step": tm["reasks_per_step"], "rounds": rounds,
            "round_ms": (episode - STEPS * step) / rounds if rounds else float("nan")}


def bench_hosts(name: str, *, modules: int, latencies_ms: list[float] | None = None, episodes: int,
                agree_episodes: int, pings: int, say: Callable[[str], None] = print) -> dict:
    """Every run at every latency over the namespace testbed, saying a row per run; returns the figures.

    UserError when namespaces cannot be built here; RunFailed when a run fails."""
    from coordinator.rigs.hosts_testbed import HostsTestbed
    from coordinator.rigs.netns import unavailable
    from scenarios.loader import load

    why = unavailable()
    if why is not None:
        raise UserError(f"bench hosts builds network namespaces: {why}")
    latencies = list(latencies_ms or LATENCIES_MS)
    base = load(name)
    half = modules // 2
    placement = {"b": tuple(range(half)), "c": tuple(range(half, modules))}
    say(f"{name}, {modules} modules (host b: 0-{half - 1}, host c: {half}-{modules - 1}; "
        f"coordinator on host a), T = {STEPS}; each host link delayed by the latency, each way")
    say(f"{'latency ms':>10} {'floor RTT ms':>12} {'condition':<9} {'schedule':<12} {'step ms':>8} "
        f"{'episode ms':>10} {'reasks/step':>11} {'rounds':>7} {'round ms':>8}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-hosts-") as tmp:
        for k, ms in enumerate(latencies):
            with HostsTestbed(Path(tmp) / f"net-{k}", placement, latency_ms=ms) as testbed:
                floor = _floor(testbed, pings)
                for j, (condition, schedule) in enumerate(ROWS):
                    schedule = schedule or base.episode.schedule
                    out = Path(tmp) / f"run-{k}-{j}"
                    run = testbed.launch(out, [name, "--modules", str(modules), "--condition", condition,
                                               "--episodes", str(agree_episodes if condition == C.AGREE_RC else episodes),
                                               "--set", f"episode.steps={STEPS}",
                                               "--set", f"episode.schedule={schedule}"])
                    if run.finish(RUN_TIMEOUT) != 0:
                        log = (out / "run-0" / "logs" / "coordinator.log").read_text(errors="replace")
                        raise RunFailed(f"the {condition} run at {ms:g} ms failed; its coordinator's log ends:\n"
                                        f"{log[-LOG_TAIL_CHARS:]}")
                    r = _row(out, ms, floor, condition, schedule)
                    rows.append(r)
                    say(f"{ms:10g} {floor:12.2f} {condition:<9} {schedule:<12} {r['step_ms']:8.2f} "
                        f"{r['episode_ms']:10.1f} {r['reasks_per_step']:11.2f} {r['rounds']:7.0f} {r['round_ms']:8.2f}")
    say("step ms, episode ms: the coordinator's means; round ms: (episode - T x step) / rounds, the end of an "
        "episode per exchange round; floor: median zenoh round trip host a <-> host b through both routers and the link")
    return {"scenario": name, "modules": modules, "steps": STEPS, "episodes": episodes,
            "agree_episodes": agree_episodes, "rows": rows}
