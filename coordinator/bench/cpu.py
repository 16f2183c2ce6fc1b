"""``dgaps bench cpu``: the CPU each pattern of the zenoh runtime costs, beside its floor and the cores' own work.

Core objects: ``bench_cpu`` (the table and its figures), ``zenoh_cpu`` (CPU
seconds and rounds of one real zenoh run, all its processes) and
``cores_cpu`` (the same run's protocol and cores in memory:
``coordinator.simulation.memory_stack``, one process, no transport).

Where the processes outnumber the cores (16 on this machine's 2), every
pattern is CPU-bound, so CPU, not wall time, says what a pattern costs,
and CPU is far steadier than wall time on a shared machine. For each
pattern it says, in CPU milliseconds summed over every process:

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
floor's own; ``/bound`` is dgaps / (floor + cores). With ``--against
TREE`` (``coordinator.bench.against``) the other checkout's own ``dgaps
bench cpu`` runs after each of this one's, ``--repeat`` times, and the
medians are set side by side. Numbers, not assertions.
"""

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from coordinator.bench.against import Tree, median, runs_and_medians
from coordinator.bench.runtime import LOADED_STOP_TIMEOUT, floor, sealed_sizes
from scenarios.conditions import ConditionName as C
from coordinator.errors import UserError
from scenarios.loader import load, replace, resized

RUNS = {"sync": (C.DGAPS, "synchronous"), "seq": (C.DGAPS, "sequential"), "rc": (C.AGREE_RC, "synchronous")}
"""The zenoh runs measured: name -> condition, schedule."""


def zenoh_cpu(scenario, condition: str, out: Path) -> tuple[float, int, int, dict, dict]:
    """One real zenoh run of scenario: (CPU seconds of all its processes over every episode but the first
    and the last, those episodes, their rounds, timing.json, sealed sizes by kind).

    The first holds start-up; by the last one's progress line the processes may be exiting."""
    from coordinator.core.coordinator_core import PROGRESS_INTERVAL
    from coordinator.processes.launcher import LaunchOptions, launch_run
    from coordinator.processes.process_stats import CpuSampler
    from coordinator.results import read_metrics
    from protocol.keys import new_run_id

    sampler = CpuSampler(new_run_id())
    res = launch_run(scenario, condition, seed=0, run=0, out=out, progress=sampler,
                     options=LaunchOptions(stop_timeout=LOADED_STOP_TIMEOUT, run_id=sampler.run_id))
    done = sorted(sampler.cpu)
    if len(done) < 3:
        raise UserError(f"the {condition} run's episodes were too short to sample (progress lines come at most "
                        f"every {PROGRESS_INTERVAL:g} s; {len(done)} came): give it more --episodes")
    first, last = done[0], done[-2]
    rounds = read_metrics(out / "run-0" / "metrics.csv")["rounds"][first:last]
    return (sampler.cpu[last] - sampler.cpu[first], last - first, int(sum(rounds)), res.timing,
            sealed_sizes(out / "run-0"))


def cores_cpu(scenario, condition: str) -> tuple[float, int]:
    """(CPU seconds, rounds) of the run in memory: the coordinator's core and every module node, no transport."""
    from coordinator.simulation.memory_stack import MemoryStack, untimed_config

    stack = MemoryStack(untimed_config(scenario, condition, seed=0, run=0), seed=1)
    t = time.process_time()
    stack.run()
    return time.process_time() - t, sum(r.rounds for r in stack.rows)


def _measured(base, episodes: int, floor_steps: int, floor_rounds: int, say: Callable[[str], None]):
    """(zenoh: name -> CPU s per episode, rounds per episode, timing; memory: name -> CPU s, rounds per episode;
    the floor's figures; re-asks per sequential step)."""
    zen, mem, sizes = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-cpu-") as tmp:
        for name, (condition, schedule) in RUNS.items():
            sc = replace(base, "episode", schedule=schedule, episodes=2 + episodes)
            cpu, done, rounds, timing, sized = zenoh_cpu(sc, condition, Path(tmp) / name)
            zen[name] = (cpu / done, rounds / done, timing)
            sizes.update(sized)
            cpu, rounds = cores_cpu(replace(sc, "episode", episodes=episodes), condition)
            mem[name] = (cpu / episodes, rounds / episodes)
            say(f"{name}: {condition} {schedule}, {done} episodes measured")
        reasks = zen["seq"][2]["reasks_per_step"]
        f = floor(base.robot.modules, base.robot.width, sizes, reasks, floor_steps, floor_rounds, exchanges=1)
    return zen, mem, f, reasks


def bench_cpu(name: str, *, modules: int, episodes: int, floor_steps: int, floor_rounds: int,
              against: Path | None = None, repeat: int = 1, say: Callable[[str], None] = print,
              note: Callable[[str], None] = print) -> dict:
    """Each pattern's CPU beside its floor and the cores' work: the table said line by line (note: a line per
    run as it ends); returns the figures (CPU ms per step or round, every process summed).

    repeat: runs (with against: of this checkout and that one, in turn), then each pattern's medians."""
    other = None if against is None else Tree.at(against)  # refused before any work
    base = resized(load(name), modules)

    def ours() -> dict:
        figures = _figures(base, episodes, floor_steps, floor_rounds, note)
        _say_table(figures["patterns"], modules, say)
        return figures

    if other is None and repeat == 1:
        return ours()
    args = [name, "--modules", str(modules), "--episodes", str(episodes), "--floor-steps", str(floor_steps),
            "--floor-rounds", str(floor_rounds)]
    done = runs_and_medians(ours, other, "cpu", args, repeat, _medians, note)
    _say_medians(done["medians"], repeat, against, say)
    return {"scenario": base.scenario.name, "modules": modules, "episodes": episodes, "repeat": repeat,
            "against": None if against is None else str(against), **done}


def over_bound(p: dict) -> float:
    """dgaps's CPU over the bound's (floor + cores): 1 is the least a transport that costs nothing more allows."""
    return p["dgaps_ms"] / (p["floor_ms"] + p["cores_ms"])


def _medians(runs: list[dict]) -> dict:
    """pattern -> the median over runs of its dgaps CPU, its ratio to the floor and to the bound."""
    return {key: {"dgaps_ms": median(r["patterns"][key]["dgaps_ms"] for r in runs),
                  "ratio": median(r["patterns"][key]["ratio"] for r in runs),
                  "over_bound": median(over_bound(r["patterns"][key]) for r in runs)}
            for key in runs[0]["patterns"]}


def _say_medians(medians: dict, repeat: int, against: Path | None, say: Callable[[str], None]) -> None:
    mine, theirs = medians["this"], medians["other"]
    say(f"median of {repeat} run(s), CPU ms per pattern; over bound: dgaps / (floor + cores)"
        + (f"; beside {against}, in turn" if theirs else ""))
    say(f"{'pattern':<20} {'dgaps':>8} {'/floor':>7} {'/bound':>7}"
        + (f" {'other':>8} {'/floor':>7} {'/bound':>7} {'other/this':>11}" if theirs else ""))
    for key, p in mine.items():
        line = f"{key:<20} {p['dgaps_ms']:8.2f} {p['ratio']:7.2f} {p['over_bound']:7.2f}"
        if theirs:
            q = theirs[key]
            line += f" {q['dgaps_ms']:8.2f} {q['ratio']:7.2f} {q['over_bound']:7.2f} {q['dgaps_ms'] / p['dgaps_ms']:11.2f}"
        say(line)


def _figures(base, episodes: int, floor_steps: int, floor_rounds: int, note: Callable[[str], None]) -> dict:
    """One run's figures: each pattern's CPU (dgaps, floor, cores), its bound and ratio."""
    steps = base.episode.steps
    zen, mem, f, reasks = _measured(base, episodes, floor_steps, floor_rounds, note)
    round_z = (zen["rc"][0] - zen["sync"][0]) / zen["rc"][1]
    round_m = (mem["rc"][0] - mem["sync"][0]) / mem["rc"][1]
    rows = {"synchronous_step": ("synchronous step", zen["sync"][0] / steps, mem["sync"][0] / steps,
                                 f["step_cpu_ms"] / 1e3),
            "sequential_step": (f"sequential step ({reasks:.2f} re-asks)", zen["seq"][0] / steps,
                                mem["seq"][0] / steps, f["sequential_cpu_ms"] / 1e3),
            "exchange_round": (f"exchange round ({zen['rc'][1]:.0f} an episode)", round_z, round_m,
                               f["round_cpu_ms"] / 1e3)}
    patterns = {key: {"label": label, "dgaps_ms": ours * 1e3, "floor_ms": theirs * 1e3, "cores_ms": cores_s * 1e3,
                      "bound": (theirs + cores_s) / theirs, "ratio": ours / theirs}
                for key, (label, ours, cores_s, theirs) in rows.items()}
    return {"scenario": base.scenario.name, "modules": base.robot.modules, "episodes": episodes,
            "floor_steps": floor_steps, "floor_rounds": floor_rounds, "reasks_per_step": reasks, "patterns": patterns}


def _say_table(patterns: dict, modules: int, say: Callable[[str], None]) -> None:
    cores = len(os.sched_getaffinity(0))
    say(f"CPU milliseconds, every process summed, {modules} modules (this machine: {cores} cores)")
    say(f"{'pattern':<34} {'dgaps':>8} {'floor':>8} {'cores':>8} {'bound':>6} {'dgaps/floor':>12} {'/bound':>7}")
    for p in patterns.values():
        say(f"{p['label']:<34} {p['dgaps_ms']:8.2f} {p['floor_ms']:8.2f} {p['cores_ms']:8.2f} {p['bound']:6.2f} "
            f"{p['ratio']:12.2f} {over_bound(p):7.2f}")
    say("dgaps: real zenoh runs, start-up and shutdown left out; floor: coordinator/rigs/zenoh_floor.py, same "
        "processes and sizes; cores: the same work in memory, no transport; bound: (floor + cores) / floor, the "
        "least dgaps/floor can be; /bound: dgaps / (floor + cores)")
