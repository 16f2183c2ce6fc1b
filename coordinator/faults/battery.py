"""A fixed, seeded battery of faults on short zenoh runs, each beside the same run without faults; a row each.

Core objects: ``battery_base`` (the scenario a battery or a storm runs on:
the episode budget, the exchange capped at ``MAX_ROUNDS`` rounds, no faults
of its own), ``battery_scenarios`` (name -> scenario with that fault, as
functions of the run's size), ``run_battery`` (every run into
out/<name>/), ``battery_ok`` and ``table``.

Each row: the fault; how long until the system saw it (ms: the kill or stop
to the coordinator's loss, by liveliness for a kill and by the reply timeout
for a hang; the coordinator's SIGKILL to the launcher noticing); whether the
run finished (for the coordinator kill: after a resume); episodes lost
(missing from metrics.csv) and counted twice, both must be 0; the learning
figure, mean dx over the run (= the final smoothed dx while the run is
shorter than the smoothing window), against the run without faults. The
launcher and numpy are imported when a battery runs.
"""

import time
from collections.abc import Callable
from pathlib import Path

from scenarios.loader import Scenario, replace

MAX_ROUNDS = 30
"""A battery's or storm's exchange is capped at this many rounds an episode, to keep it to a few minutes."""


def battery_base(scenario: Scenario, episodes: int) -> Scenario:
    """scenario with the battery's budget: episodes, the exchange capped at MAX_ROUNDS, no faults of its own."""
    scenario = replace(scenario, "episode", episodes=episodes)
    scenario = replace(scenario, "agreement", max_rounds=min(scenario.agreement.max_rounds, MAX_ROUNDS))
    return replace(scenario, "faults", loss=0.0, duplicate=0.0, delay_ms=0.0, reorder=0.0, events=[])


def _events(kind: str, module: int, episode: int, step: int, duration: int = 0, group=()) -> dict:
    return {"kind": kind, "module": module, "episode": episode, "step": step, "duration": duration,
            "group": list(group)}


def battery_scenarios(base: Scenario) -> dict[str, Scenario]:
    """The battery's faults on `base`: name -> scenario (the first, 'none', has no fault)."""
    n, e, t = base.robot.modules, base.episode.episodes, base.episode.steps
    at, victim = max(1, e // 3), n // 2
    half = list(range(n // 2))  # the bottom rows: a connected part of the start configuration
    cases = {
        "none": {},
        "kill": {"events": [_events("kill", victim, at, t // 2)]},
        "kill + restart": {"events": [_events("kill", victim, at, t // 2, duration=2)]},
        "hang + resume": {"events": [_events("hang", victim, at, t // 2, duration=2)]},
        "20% loss": {"loss": 0.2},
        "duplication + reorder": {"duplicate": 0.2, "reorder": 0.2},
        "partition": {"events": [_events("partition", -1, at, 0, duration=2, group=half)]},
        "coordinator kill + resume": {"events": [_events("kill-coordinator", -1, at, t // 2)]},
    }
    return {name: replace(base, "faults", **changes) for name, changes in cases.items()}


def _seen(faults: dict) -> tuple[float | None, str]:
    lost = [ev for ev in faults.get("events", []) if ev["event"] == "lost" and "seen_ms" in ev]
    return (lost[0]["seen_ms"], lost[0]["how"]) if lost else (None, "")


def _row(name: str, out: Path, episodes: int, seen, how: str, finished: bool, wall: float) -> dict:
    import numpy as np

    from coordinator import results

    row = {"fault": name, "seen_ms": seen, "seen_by": how, "finished": finished, "episodes_lost": None,
           "episodes_twice": None, "mean_dx": None, "wall_s": round(wall, 1)}
    metrics = results.run_dir(out, 0) / "metrics.csv"
    if finished and metrics.exists():
        m = results.read_metrics(metrics)
        done = m["episode"].astype(int).tolist()
        row["episodes_lost"] = len(set(range(episodes)) - set(done))
        row["episodes_twice"] = len(done) - len(set(done))
        row["mean_dx"] = float(np.mean(m["dx"]))
    return row


def _one(name: str, scenario: Scenario, condition: str, seed: int, d: Path, options, follow,
         say: Callable[[str], None]) -> dict:
    """One battery run into d (a coordinator kill: resumed), as its row."""
    from coordinator.processes.launcher import CoordinatorKilled, LaunchError, launch_run

    t0 = time.perf_counter()
    seen, how, finished = None, "", True
    try:
        res = launch_run(scenario, condition, seed=seed, run=0, out=d, options=options, progress=follow)
        seen, how = _seen(res.faults)
    except CoordinatorKilled as exc:
        seen, how = round(exc.seen_ms, 1), "launcher"
        try:
            launch_run(scenario, condition, seed=seed, run=0, out=d, options=options, resume=True, progress=follow)
        except LaunchError as again:
            say(f"{name}: the resumed run failed: {again}")
            finished = False
    except LaunchError as exc:
        say(f"{name}: failed: {exc}")
        finished = False
    return _row(name, d, scenario.episode.episodes, seen, how, finished, time.perf_counter() - t0)


def run_battery(base: Scenario, condition: str, seed: int, out: Path, options: "LaunchOptions",
                say=lambda text: None, progress=None) -> list[dict]:
    """Every battery run into out/<name>/; a row per fault (see the module docstring).

    progress: a ``coordinator.progress.Progress`` over every run's episodes, or None."""
    from coordinator import results
    from coordinator.progress import JournalProgress

    rows = []
    for name, scenario in battery_scenarios(base).items():
        d = out / name.replace(" + ", "-").replace(" ", "-").replace("%", "pct")
        say(f"{name} ...")
        follow = None if progress is None else JournalProgress(results.run_dir(d, 0), progress)
        rows.append(_one(name, scenario, condition, seed, d, options, follow, say))
    clean = rows[0]["mean_dx"]
    for row in rows:
        row["clean_mean_dx"] = clean
    return rows


def battery_ok(rows: list[dict]) -> bool:
    """Every battery run finished, none lost an episode or counted one twice."""
    return all(r["finished"] and r["episodes_lost"] == 0 and r["episodes_twice"] == 0 for r in rows)


def table(rows: list[dict]) -> str:
    head = ("fault", "seen (ms)", "by", "finished", "episodes lost", "twice", "mean dx", "clean mean dx", "wall s")
    body = []
    for r in rows:
        fmt = lambda v, f="{:.3f}": "-" if v is None else f.format(v)  # noqa: E731
        body.append((r["fault"], fmt(r["seen_ms"], "{:.1f}"), r["seen_by"] or "-", "yes" if r["finished"] else "NO",
                     fmt(r["episodes_lost"], "{}"), fmt(r["episodes_twice"], "{}"), fmt(r["mean_dx"]),
                     fmt(r["clean_mean_dx"]), f"{r['wall_s']:.1f}"))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:]])
