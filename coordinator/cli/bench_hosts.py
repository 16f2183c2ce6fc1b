"""``dgaps bench-hosts``: what a host link's latency costs a run over several hosts, in one table.

Core objects: ``add_arguments`` and ``main``. Needs root: for each one-way
link latency (``--latency-ms``, default 0, 1 and 5 ms) it builds the
namespace testbed of tests/test_hosts.py (``coordinator.rigs.hosts_testbed``;
the coordinator on host a, the modules split over hosts b and c), with a
``coordinator.rigs.delay_line`` on each host link, measures the zenoh
round trip from host a to host b through the routers and the link (the
floor), and runs ``dgaps`` under both schedules, ``agree-rc`` and
``flood-id`` (the scenario's schedule). It prints a row per run, as it finishes: the
coordinator's mean step and episode times (``timing.json``; means, because
the re-asks of the sequential schedule fall on some steps only), re-asks per
step, exchange rounds per episode and the end of an episode per round. docs/how-to/several-hosts.md
gives the model these numbers fit and what they mean for 1000 modules.
"""

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

from coordinator.cli.errors import UserError

ROWS = (("dgaps", "synchronous"), ("dgaps", "sequential"), ("agree-rc", None), ("flood-id", None))
"""The runs at every latency: condition, schedule (None: the scenario's)."""
STEPS = 50


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--modules", type=int, default=6, metavar="N", help="robot size, split over two hosts (default: 6)")
    p.add_argument("--latency-ms", type=float, action="append", metavar="MS",
                   help="one-way latency of each host link; repeatable (default: 0 1 5)")
    p.add_argument("--episodes", type=int, default=10, metavar="E", help="episodes of each dgaps run (default: 10)")
    p.add_argument("--agree-episodes", type=int, default=3, metavar="E", help="episodes of the agree-rc run (default: 3)")
    p.add_argument("--pings", type=int, default=300, metavar="K", help="round trips timed for the floor (default: 300)")


def _floor(testbed, pings: int) -> float:
    """Median zenoh round trip (ms) between host a and host b, each through its own router."""
    from coordinator.rigs.hosts_testbed import LOCAL_ROUTER
    from coordinator.rigs.netns import Lines, Testbed

    me = [sys.executable, "-m", "coordinator.cli.bench_zenoh"]
    ping = testbed.net.start("a", [*me, "ping", LOCAL_ROUTER, str(pings), "router"])
    pong = testbed.net.start("b", [*me, "pong", LOCAL_ROUTER, "0", "router"])
    try:
        line = Lines(ping.stdout).wait_for(lambda text: len(text.split()) == 2, 120.0)
        return float(line.split()[0]) / 1e3
    finally:
        Testbed.stop(ping)
        Testbed.stop(pong)


def main(args) -> int:
    from coordinator.results import read_metrics
    from coordinator.rigs.hosts_testbed import HostsTestbed
    from coordinator.rigs.netns import unavailable
    from scenarios.loader import load

    why = unavailable()
    if why is not None:
        raise UserError(f"bench-hosts builds network namespaces: {why}")
    latencies = args.latency_ms or [0.0, 1.0, 5.0]
    if any(ms < 0 for ms in latencies):
        raise UserError("--latency-ms must be non-negative")
    if args.modules < 2 or args.episodes < 1 or args.agree_episodes < 1 or args.pings < 1:
        raise UserError("--modules must be at least 2 (two hosts), --episodes, --agree-episodes and --pings at least 1")
    base = load(args.scenario)
    half = args.modules // 2
    placement = {"b": tuple(range(half)), "c": tuple(range(half, args.modules))}
    print(f"{args.scenario}, {args.modules} modules (host b: 0-{half - 1}, host c: {half}-{args.modules - 1}; "
          f"coordinator on host a), T = {STEPS}; each host link delayed by the latency, each way")
    print(f"{'latency ms':>10} {'floor RTT ms':>12} {'condition':<9} {'schedule':<12} {'step ms':>8} "
          f"{'episode ms':>10} {'reasks/step':>11} {'rounds':>7} {'round ms':>8}", flush=True)

    with tempfile.TemporaryDirectory(prefix="dgaps-bench-hosts-") as tmp:
        for k, ms in enumerate(latencies):
            with HostsTestbed(Path(tmp) / f"net-{k}", placement, latency_ms=ms) as testbed:
                floor = _floor(testbed, args.pings)
                for j, (condition, schedule) in enumerate(ROWS):
                    schedule = schedule or base.episode.schedule
                    episodes = args.agree_episodes if condition == "agree-rc" else args.episodes
                    out = Path(tmp) / f"run-{k}-{j}"
                    run = testbed.launch(out, [args.scenario, "--modules", str(args.modules), "--condition", condition,
                                               "--episodes", str(episodes), "--set", f"episode.steps={STEPS}",
                                               "--set", f"episode.schedule={schedule}"])
                    if run.finish(1800.0) != 0:
                        log = (out / "run-0" / "logs" / "coordinator.log").read_text(errors="replace")
                        print(f"dgaps bench-hosts: error: the {condition} run at {ms:g} ms failed; its coordinator's "
                              f"log ends:\n{log[-1500:]}", file=sys.stderr)
                        return 1
                    tm = json.loads((out / "run-0" / "timing.json").read_text())
                    rounds = statistics.median(read_metrics(out / "run-0" / "metrics.csv")["rounds"])
                    step, episode = tm["step_ms_mean"], tm["episode_ms_mean"]
                    per_round = (episode - STEPS * step) / rounds if rounds else float("nan")
                    print(f"{ms:10g} {floor:12.2f} {condition:<9} {schedule:<12} {step:8.2f} {episode:10.1f} "
                          f"{tm['reasks_per_step']:11.2f} {rounds:7.0f} {per_round:8.2f}", flush=True)
    print("step ms, episode ms: the coordinator's means; round ms: (episode - T x step) / rounds, the end of an "
          "episode per exchange round; floor: median zenoh round trip host a <-> host b through both routers and the link")
    return 0
