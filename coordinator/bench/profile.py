"""``dgaps bench profile``: where the CPU of a zenoh run goes, by process, thread and step of the message path.

Core objects: ``bench_profile`` (the tables and their figures),
``profile_run`` (one profiled run) and ``window`` (what changed between two
snapshots).

For each checkout (alternately, when ``--against`` names another) it runs
dgaps and agree-rc, each under the synchronous schedule, by that
checkout's own launcher (in a child process of its Python) with the
profiling rig (``coordinator/rigs/path_profile``) on the path of every
process. Over the episodes from the first progress line to the last
but one (by the last the processes may be exiting) it reads, from /proc,
the CPU time of every thread of every process (a module's and the
coordinator's main thread, zenoh's ``rx``, ``tx`` and ``app`` pools,
the rest), the rig's own time of each step of the message path in the main
threads, and the run's wire counts (messages and sealed bytes put on the
wire, by kind). A synchronous step is dgaps's CPU over its steps; an
exchange round is agree-rc's CPU beyond dgaps's per episode over its
rounds (as ``dgaps bench cpu`` takes it). The floor
(``coordinator/rigs/zenoh_floor.py``) runs the same patterns with the
sizes this checkout put on the wire, and its threads are read the same way.

What it says, per step and per round, in microseconds of CPU summed over
the processes: by process and thread beside the floor's; the main threads'
CPU by step of the path (each step's own time: a step's wrapped callees are
their own rows; "the rest of the loop" is what no step holds), per message
the process took in; messages and bytes put on the wire beside the floor's.
The rig's timers cost a little themselves (a few us per wrapped call, and a
dump of its tallies at every progress line), so the rows are a little above
an unprofiled run's. Numbers, not assertions.
"""

import json
import os
import signal
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

from coordinator.bench.against import Tree
from coordinator.bench.runtime import floor
from coordinator.errors import UserError
from scenarios.conditions import ConditionName as C
from scenarios.loader import load, resized

RIG = Path(__file__).resolve().parent.parent / "rigs" / "path_profile"
RUNS = (("step", C.DGAPS), ("round", C.AGREE_RC))
"""What each run measures: the synchronous step (dgaps), the exchange round (agree-rc beyond dgaps)."""
RUN_TIMEOUT = 900.0
"""Seconds a profiled run may take."""
ROLES = (("coordinator", "coordinator.core.zenoh_coordinator"), ("module", "module_node"))
"""Process role -> what its command line holds."""
PATH_ROWS = ("receive (zenoh pull)", "take the sample", "open envelope", "decode", "experience codec", "count bytes",
             "node or core", "encode", "seal envelope", "send (zenoh put)", "carry out effects", "launcher poll")
"""The rig's steps of the path, in the order a message meets them (``coordinator/rigs/path_profile``)."""


def _threads(pid: int) -> dict[str, float]:
    """CPU seconds of pid's live threads by kind: main, zenoh rx/tx/app/..., other."""
    out: dict[str, float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for task in tasks:
        try:
            ns = int(Path(f"/proc/{pid}/task/{task}/schedstat").read_text().split()[0])
            pool = Path(f"/proc/{pid}/task/{task}/comm").read_text().strip().split("-")[0]
        except OSError:
            continue
        kind = "main" if int(task) == pid else f"zenoh {pool}" if pool in ("app", "tx", "rx", "net", "acc") else "other"
        out[kind] = out.get(kind, 0.0) + ns / 1e9
    return out


def _role(pid: int) -> str | None:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return None
    return next((role for role, mark in ROLES if mark in cmd), None)


def _processes(out: Path) -> dict[int, str]:
    from coordinator.processes.launcher import processes_mentioning  # imported before the run starts: it is slow

    return {pid: role for pid in processes_mentioning(str(out)) if (role := _role(pid)) is not None}


def window(before: dict, after: dict) -> dict[str, float]:
    """CPU seconds by "role thread" between two snapshots {pid: (role, threads)} (processes in both)."""
    out: dict[str, float] = {}
    for pid, (role, threads) in after.items():
        if pid in before:
            for kind, s in threads.items():
                key = f"{role} {kind}"
                out[key] = out.get(key, 0.0) + s - before[pid][1].get(kind, 0.0)
    return out


def _steps_of(dumps: Path, signals: int) -> dict[str, dict]:
    """role -> {"main": main thread seconds, step: (own seconds, calls)} over the window: the first and the last
    of the dumps of each process that took every one of the signals."""
    by_pid: dict[int, list[dict]] = {}
    for f in dumps.glob("*.json"):
        doc = json.loads(f.read_text())
        by_pid.setdefault(doc["pid"], []).append(doc)
    out: dict[str, dict] = {}
    for docs in by_pid.values():
        role = next((r for r, mark in ROLES if mark in " ".join(docs[0]["argv"])), None)
        if role is None or len(docs) != signals:
            continue
        a, b = min(docs, key=lambda d: d["main_thread_ns"]), max(docs, key=lambda d: d["main_thread_ns"])
        mine = out.setdefault(role, {"main": 0.0})
        mine["main"] += (b["main_thread_ns"] - a["main_thread_ns"]) / 1e9
        for step, (ns, calls) in b["steps"].items():
            ns0, calls0 = a["steps"].get(step, (0, 0))
            s, n = mine.get(step, (0.0, 0))
            mine[step] = (s + (ns - ns0) / 1e9, n + calls - calls0)
    return out


def _wire(run_dir: Path, first: int, last: int) -> dict[str, tuple[int, int]]:
    """kind -> (messages put, sealed bytes put) by every process in episodes first..last-1."""
    from protocol import wire_count

    out: dict[str, tuple[int, int]] = {}
    for path in (run_dir / wire_count.WIRE_DIR).glob("*.json"):
        for r in wire_count.read(path)["rows"]:
            if r["direction"] == "sent" and first <= r["episode"] < last:
                n, b = out.get(r["kind"], (0, 0))
                out[r["kind"]] = (n + r["messages"], b + r["sealed_bytes"])
    return out


_CHILD = """
import sys
from pathlib import Path
from coordinator.processes.launcher import LaunchOptions, launch_run
from scenarios.loader import load, replace, resized
name, modules, condition, episodes, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), Path(sys.argv[5])
scenario = replace(resized(load(name), modules), "episode", schedule="synchronous", episodes=episodes)
done = [0]
def progress(k):
    done[0] += k
    print("progress", done[0], flush=True)
launch_run(scenario, condition, seed=0, run=0, out=out, progress=progress, options=LaunchOptions(stop_timeout=30.0))
print("done", flush=True)
"""
"""One run of a checkout's runtime, by its own launcher (run in that checkout): progress lines on stdout."""


def profile_run(tree: Tree, scenario: str, modules: int, condition: str, episodes: int, out: Path) -> dict:
    """One profiled run of `tree`'s runtime: CPU by thread, the path's steps, wire counts over the window."""
    _processes(out)  # its imports, before the run's first episodes pass
    dumps = out / "path"
    dumps.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(RIG), os.environ.get("PYTHONPATH")))),
           "PATH_PROFILE_DIR": str(dumps)}
    total = episodes + 2
    cmd = [tree.python, "-c", _CHILD, scenario, str(modules), condition, str(total), str(out / "run")]
    snaps = []
    with subprocess.Popen(cmd, cwd=tree.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        # A snapshot at every progress line but the last (by then the processes may be exiting): the lines come
        # at most every PROGRESS_INTERVAL s of the coordinator's, so short episodes come several to a line.
        for line in proc.stdout:
            words = line.split()
            if words[:1] == ["progress"] and int(words[1]) < total:
                pids = _processes(out)
                snaps.append((int(words[1]), {pid: (role, _threads(pid)) for pid, role in pids.items()}))
                for pid in pids:
                    os.kill(pid, signal.SIGUSR1)
        try:
            err = proc.communicate(timeout=RUN_TIMEOUT)[1]
        except subprocess.TimeoutExpired:
            proc.kill()
            raise UserError(f"the profiled {condition} run of {tree.root} did not end in {RUN_TIMEOUT:g} s") from None
    if proc.returncode != 0:
        raise UserError(f"the profiled {condition} run of {tree.root} failed (status {proc.returncode}): "
                        f"{err.strip().splitlines()[-1:]}")
    if len(snaps) < 2:
        from coordinator.core.coordinator_core import PROGRESS_INTERVAL

        raise UserError(f"the profiled {condition} run's episodes were too short to take a window of (progress "
                        f"lines come at most every {PROGRESS_INTERVAL:g} s; {len(snaps)} came before the last): "
                        f"give it more --episodes")
    signals = len(snaps)
    (first, a), (last, b) = snaps[0], snaps[-1]
    from coordinator.results import read_metrics

    run_dir = out / "run" / "run-0"
    rounds = int(sum(read_metrics(run_dir / "metrics.csv")["rounds"][first:last]))
    return {"episodes": last - first, "rounds": rounds, "cpu": window(a, b), "path": _steps_of(dumps, signals),
            "wire": _wire(run_dir, first, last)}


def _median_run(runs: list[dict]) -> dict:
    """The run whose CPU an episode is the median of runs (the lower one of an even count)."""
    ranked = sorted(runs, key=lambda r: sum(r["cpu"].values()) / r["episodes"])
    return ranked[(len(ranked) - 1) // 2]


def _per(run: dict, base: dict | None, steps: int) -> tuple[dict, float]:
    """(thread -> seconds per unit, units per episode): a step of dgaps, or agree-rc's round beyond dgaps."""
    if base is None:
        units = run["episodes"] * steps
        return {k: v / units for k, v in run["cpu"].items()}, steps
    per_episode = run["rounds"] / run["episodes"]
    keys = set(run["cpu"]) | set(base["cpu"])
    return {k: (run["cpu"].get(k, 0.0) / run["episodes"] - base["cpu"].get(k, 0.0) / base["episodes"])
            / per_episode for k in keys}, per_episode


def _floor_threads(f: dict, pattern: str) -> dict[str, float]:
    names = {"hub": "coordinator", "peer": "module"}
    return {f"{names[k.split()[0]]} {k.split(' ', 1)[1]}": v / 1e3 for k, v in f[f"{pattern}_threads_ms"].items()}


def bench_profile(scenario: str, *, modules: int, episodes: int, against: Path | None, floor_steps: int,
                  floor_rounds: int, repeat: int = 1, say: Callable[[str], None] = print,
                  note: Callable[[str], None] = print) -> dict:
    """Profile this checkout's runtime (and `against`'s), say the tables, return the figures.

    repeat: runs of each checkout and pattern, one checkout's and the other's in turn; each table is the run
    whose CPU per step (per round) is the median of them."""
    trees = {"this": Tree.here()}
    if against is not None:
        trees["other"] = Tree.at(against)  # refused before any work
    base = resized(load(scenario), modules)
    steps = base.episode.steps
    done: dict[str, dict[str, list]] = {name: {what: [] for what, _ in RUNS} for name in trees}
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-profile-") as tmp:
        for k in range(repeat):
            for what, condition in RUNS:
                for name, tree in trees.items():  # alternately: one checkout's run, then the other's
                    r = profile_run(tree, scenario, modules, condition, episodes, Path(tmp) / f"{name}-{what}-{k}")
                    done[name][what].append(r)
                    note(f"{name}: {condition} synchronous, {r['episodes']} episodes profiled, "
                         f"{sum(r['cpu'].values()) / r['episodes']:.2f} s of CPU an episode")
    runs = {name: {what: _median_run(rs) for what, rs in by.items()} for name, by in done.items()}
    sizes = _sealed(runs["this"], steps)
    f = floor(modules, base.robot.width, sizes, 0.0, floor_steps, floor_rounds, exchanges=1)
    figures = {"modules": modules, "episodes": episodes, "repeat": repeat,
               "against": None if against is None else str(against),
               "trees": {}, "floor": {"step": _floor_threads(f, "step"), "round": _floor_threads(f, "round"),
                                      "sizes": sizes, "puts_per_round": _edges(base) * 2}}
    for name, r in runs.items():
        step, _ = _per(r["step"], None, steps)
        rnd, per_episode = _per(r["round"], r["step"], steps)
        stepping = set(r["step"]["wire"])  # the round's own kinds: those the dgaps run does not send
        figures["trees"][name] = {"step": step, "round": rnd, "rounds_per_episode": per_episode,
                                  "path": {w: r[w]["path"] for w in ("step", "round")},
                                  "wire": {"step": _wire_per(r["step"]["wire"], r["step"]["episodes"] * steps),
                                           "round": _wire_per({k: v for k, v in r["round"]["wire"].items()
                                                               if k not in stepping}, r["round"]["rounds"])}}
    _say_tables(figures, modules, say)
    return figures


def _sealed(r: dict, steps: int) -> dict[str, float]:
    """Sealed bytes per put, by the kinds the floor sends (the step run's and the round run's)."""
    sizes = {}
    for what in ("step", "round"):
        for kind, (n, b) in r[what]["wire"].items():
            if n:
                sizes.setdefault(kind, b / n)
    return {k: sizes.get(k, 0.0) for k in ("observe_all", "act", "observe", "experience_share")}


def _wire_per(wire: dict, units: int) -> dict[str, tuple[float, float]]:
    return {k: (n / units, b / units) for k, (n, b) in sorted(wire.items())}


def _edges(scenario) -> int:
    """Face links of the robot's initial configuration (the floor's graph)."""
    from coordinator.physics.lattice import Lattice, initial_cells

    lattice = Lattice(initial_cells(scenario.robot.modules, scenario.robot.width))
    return sum(len(lattice.neighbours(i)) for i in range(scenario.robot.modules)) // 2


def _say_tables(fig: dict, modules: int, say: Callable[[str], None]) -> None:
    names = list(fig["trees"])
    for what, unit in (("step", "synchronous step"), ("round", "exchange round")):
        say(f"CPU per {unit}, us, {modules} modules, every process summed "
            f"({', '.join(names)}{' (--against)' if 'other' in names else ''}, floor):")
        kinds = sorted({k for t in fig["trees"].values() for k in t[what]} | set(fig["floor"][what]))
        say(f"  {'process thread':<28}" + "".join(f"{n:>10}" for n in names) + f"{'floor':>10}")
        for k in kinds:
            say(f"  {k:<28}" + "".join(f"{fig['trees'][n][what].get(k, 0.0) * 1e6:10.1f}" for n in names)
                + f"{fig['floor'][what].get(k, 0.0) * 1e6:10.1f}")
        say(f"  {'total':<28}" + "".join(f"{sum(fig['trees'][n][what].values()) * 1e6:10.1f}" for n in names)
            + f"{sum(fig['floor'][what].values()) * 1e6:10.1f}")
    for n in names:
        for what in ("step", "round"):
            say(f"{n}: main threads by step of the path, dgaps {what} run, us of own CPU per message taken in:")
            for role, steps in sorted(fig["trees"][n]["path"][what].items()):
                taken = steps.get("take the sample", (0.0, 0))[1] or 1
                held = sum(v[0] for k, v in steps.items() if k != "main")
                rows = [(k, steps[k][0]) for k in PATH_ROWS if k in steps] + [("the rest of the loop", steps["main"] - held)]
                say(f"  {role} ({taken} messages): " + ", ".join(f"{k} {s / taken * 1e6:.1f}" for k, s in rows))
        for what in ("step", "round"):
            wire = fig["trees"][n]["wire"][what]
            say(f"{n}: put on the wire per {what}: " + ", ".join(f"{k} {m:.2f} x {b / m:.0f} B" for k, (m, b) in wire.items() if m))
    f = fig["floor"]
    say(f"floor: put on the wire per step: 1 x {f['sizes']['observe_all']:.0f} B (broadcast), {modules} x "
        f"{f['sizes']['act']:.0f} B; per round: {f['puts_per_round']} x {f['sizes']['experience_share']:.0f} B "
        f"(one put per neighbour)")
