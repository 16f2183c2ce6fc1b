"""``dgaps bench-cpu``: the CPU each pattern of the zenoh runtime costs, beside its floor and the cores' own work.

Core objects: ``add_arguments``, ``main``, ``zenoh_cpu`` (CPU seconds and
rounds of one real ``dgaps run --engine zenoh``, all its processes) and
``cores_cpu`` (the same run's protocol and cores in memory:
``coordinator.simulation.memory_stack``, one process, no transport).

Where the processes outnumber the cores (16 on this machine's 2), every
pattern is CPU-bound, so CPU, not wall time, says what a pattern costs,
and CPU is far steadier than wall time on a shared machine. For each
pattern it prints, in CPU milliseconds summed over every process:

- dgaps: the runtime, from real runs of 2 + ``--episodes`` episodes, read
  from /proc as episodes are done (``process_stats.CpuSampler``), the first
  and last episodes left out with start-up and shutdown: dgaps under each schedule
  for the steps; for the exchange round, agree-rc's extra CPU over dgaps's
  under the synchronous schedule (the same steps, no re-asks), over its
  rounds;
- floor: ``coordinator/rigs/zenoh_floor.py`` with the same processes, graph, sealed
  sizes and re-asks, each pattern's CPU read from /proc around its timing;
- cores: what the coordinator's core, the module nodes, their learners and
  exchange cores and the codecs spend on the same work in memory.

``bound`` is (floor + cores) / floor: the least the dgaps / floor ratio
can be on this machine, with a transport that costs nothing beyond the
floor's own. Numbers, not assertions.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

from coordinator.cli.bench_zenoh import STOP_TIMEOUT, _sealed_sizes, floor
from coordinator.cli.errors import UserError
from scenarios.loader import load, replace, resized

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--modules", type=int, default=15, metavar="N", help="robot size (default: 15)")
    p.add_argument("--episodes", type=int, default=3, metavar="E",
                   help="episodes measured, between a first and a last one left out (default: 3)")
    p.add_argument("--floor-steps", type=int, default=500, metavar="S", help="steps the floor times of each step pattern")
    p.add_argument("--floor-rounds", type=int, default=500, metavar="K", help="exchange rounds the floor times")


def zenoh_cpu(scenario, condition: str, out: Path) -> tuple[float, int, int, dict, dict]:
    """One real zenoh run of scenario: (CPU seconds of all its processes over every episode but the first
    and the last, those episodes, their rounds, timing.json, sealed sizes by kind).

    The first holds start-up; by the last one's progress line the processes may be exiting."""
    from coordinator.results import read_metrics
    from coordinator.core.coordinator_core import PROGRESS_INTERVAL
    from coordinator.processes.launcher import LaunchOptions, launch_run
    from coordinator.processes.process_stats import CpuSampler
    from protocol.keys import new_run_id

    sampler = CpuSampler(new_run_id())
    res = launch_run(scenario, condition, seed=0, run=0, out=out, progress=sampler,
                     options=LaunchOptions(stop_timeout=STOP_TIMEOUT, run_id=sampler.run_id))
    done = sorted(sampler.cpu)
    if len(done) < 3:
        raise UserError(f"the {condition} run's episodes were too short to sample (progress lines come at most "
                        f"every {PROGRESS_INTERVAL:g} s; {len(done)} came): give it more --episodes")
    first, last = done[0], done[-2]
    rounds = read_metrics(out / "run-0" / "metrics.csv")["rounds"][first:last]
    return (sampler.cpu[last] - sampler.cpu[first], last - first, int(sum(rounds)), res.timing,
            _sealed_sizes(out / "run-0"))


def cores_cpu(scenario, condition: str) -> tuple[float, int]:
    """(CPU seconds, rounds) of the run in memory: the coordinator's core and every module node, no transport."""
    from coordinator.simulation.memory_stack import MemoryStack, untimed_config

    stack = MemoryStack(untimed_config(scenario, condition, seed=0, run=0), seed=1)
    t = time.process_time()
    stack.run()
    return time.process_time() - t, sum(r.rounds for r in stack.rows)


def main(args) -> int:
    for flag, v, least in (("--modules", args.modules, 2), ("--episodes", args.episodes, 1),
                           ("--floor-steps", args.floor_steps, 1), ("--floor-rounds", args.floor_rounds, 1)):
        if v < least:
            raise UserError(f"{flag} must be at least {least}, got {v}")
    base = resized(load(args.scenario), args.modules)
    steps = base.episode.steps
    e = args.episodes
    runs = {"sync": ("dgaps", "synchronous"), "seq": ("dgaps", "sequential"), "rc": ("agree-rc", "synchronous")}
    zen, mem, sizes = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-cpu-") as tmp:
        for name, (condition, schedule) in runs.items():
            sc = replace(base, "episode", schedule=schedule, episodes=2 + e)
            cpu, episodes, rounds, timing, sized = zenoh_cpu(sc, condition, Path(tmp) / name)
            zen[name] = (cpu / episodes, rounds / episodes, timing)
            sizes.update(sized)
            cpu, rounds = cores_cpu(replace(sc, "episode", episodes=e), condition)
            mem[name] = (cpu / e, rounds / e)
            print(f"{name}: {condition} {schedule}, {episodes} episodes measured", file=sys.stderr, flush=True)
        reasks = zen["seq"][2]["reasks_per_step"]
        f = floor(args.modules, base.robot.width, sizes, reasks, args.floor_steps, args.floor_rounds, exchanges=1)

    round_z = (zen["rc"][0] - zen["sync"][0]) / zen["rc"][1]
    round_m = (mem["rc"][0] - mem["sync"][0]) / mem["rc"][1]
    rows = [("synchronous step", zen["sync"][0] / steps, mem["sync"][0] / steps, f["step_cpu_ms"] / 1e3),
            (f"sequential step ({reasks:.2f} re-asks)", zen["seq"][0] / steps, mem["seq"][0] / steps,
             f["sequential_cpu_ms"] / 1e3),
            (f"exchange round ({zen['rc'][1]:.0f} an episode)", round_z, round_m, f["round_cpu_ms"] / 1e3)]
    print(f"CPU milliseconds, every process summed, {args.modules} modules (this machine: {_cores()} cores)")
    print(f"{'pattern':<34} {'dgaps':>8} {'floor':>8} {'cores':>8} {'bound':>6} {'dgaps/floor':>12}")
    for label, ours, cores, theirs in rows:
        print(f"{label:<34} {ours * 1e3:8.2f} {theirs * 1e3:8.2f} {cores * 1e3:8.2f} "
              f"{(theirs + cores) / theirs:6.2f} {ours / theirs:12.2f}")
    print("dgaps: real zenoh runs, start-up and shutdown left out; floor: coordinator/rigs/zenoh_floor.py, same processes and sizes; "
          "cores: the same work in memory, no transport; bound: (floor + cores) / floor, the least dgaps/floor can be")
    return 0


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0))
