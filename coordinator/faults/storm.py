"""A storm of faults over one long run: the seeded plan, and the checks read from the run's own files.

Core objects: ``STORM_KINDS`` (the mix), ``storm_events`` (K faults as
``[[faults.events]]`` tables, drawn from a ``numpy.random.Generator``),
``took_part`` (the episodes each module took part in, from the run's fault
events), ``check_run`` (what ``dgaps faults --storm`` asserts of a
finished run), ``run_storm`` (one stormy run per condition, a row each,
beside the clean run's gain), ``run_soak`` (the same with every process
sampled: ``coordinator.faults.soak``), ``storm_ok`` and ``storm_table``.

The mix: a module SIGKILLed and restarted from its checkpoint 1 to 3
episodes later, one SIGKILLed for good (at most a third of the robot), one
SIGSTOPped for 1 to 3 episodes (longer than the reply timeout: it is lost,
then continued and rejoins), a partition of the bottom rows that heals 1
to 3 episodes later, and exactly one coordinator SIGKILL in the middle third
of the run (the launcher resumes it). Faults are spread uniformly over the
run, a module has at most one at a time, and the last three episodes are
left alone so every restart and heal happens before the end.

The checks, from the run directory alone: every episode is in metrics.csv
exactly once; no module learned from an episode it did not take part in
(its checkpoint note lists the episodes its theta learned from; it took
part in an episode if it was not lost when the episode started, and under
central a rejoining module also learns the episodes it missed, from the
coordinator's catch-up, so there only the copies are compared); the
learning curve rises (mean dx of the last fifth of the run above the
first fifth); and no process with the run directory on its command line is
left.
"""

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.processes.launcher import CoordinatorKilled, LaunchError, launch_run, processes_mentioning
from module_node import checkpoint
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario, replace

STORM_KINDS = ("kill + restart", "kill", "hang", "partition")
"""The faults of a storm besides its one coordinator kill."""
WEIGHTS = (0.35, 0.1, 0.3, 0.25)
QUIET_END = 3
"""Episodes at the end of a storm with no fault starting."""


def storm_events(rng: np.random.Generator, count: int, modules: int, episodes: int, steps: int) -> list[dict]:
    """count faults (one of them the coordinator kill) as [[faults.events]] tables, in episode order."""
    if count < 1 or episodes < QUIET_END + 3 or modules < 3:
        raise ValueError("a storm needs a fault, at least 6 episodes and 3 modules")
    last = episodes - QUIET_END
    busy = np.zeros((modules, episodes + 4), dtype=bool)  # a module's fault holds it until it is back, and one more
    kills_for_good = 0
    events = [{"kind": "kill-coordinator", "module": -1, "episode": int(rng.integers(episodes // 3, 2 * episodes // 3)),
               "step": int(rng.integers(steps)), "duration": 0, "group": []}]
    at = np.sort(rng.integers(1, last, count - 1))
    for e in at.tolist():
        kind = STORM_KINDS[int(rng.choice(len(STORM_KINDS), p=WEIGHTS))]
        if kind == "kill" and kills_for_good >= modules // 3:
            kind = "kill + restart"
        d = int(rng.integers(1, 4))
        if kind == "partition":
            group = list(range(int(rng.integers(1, modules // 2 + 1))))
            events.append({"kind": "partition", "module": -1, "episode": e, "step": int(rng.integers(steps + 1)),
                           "duration": min(d, last - e), "group": group})
            continue
        free = np.flatnonzero(~busy[:, e:e + d + 2].any(axis=1))
        if not len(free):
            continue  # every module is taken: fewer faults than asked (the table says how many)
        i = int(rng.choice(free))
        forever = kind == "kill"
        kills_for_good += forever
        busy[i, e:] = busy[i, e:] | forever
        busy[i, e:e + d + 2] = True
        events.append({"kind": "hang" if kind == "hang" else "kill", "module": i, "episode": e,
                       "step": int(rng.integers(steps)), "duration": 0 if forever else min(d, last - e), "group": []})
    return sorted(events, key=lambda ev: (ev["episode"], ev["step"]))


def took_part(events: list[dict], modules: int, episodes: int) -> np.ndarray:
    """modules x episodes: whether each module was taking part when each episode started (from the fault events)."""
    part = np.ones((modules, episodes), dtype=bool)
    for ev in sorted((ev for ev in events if ev.get("event") in ("lost", "rejoined")),
                     key=lambda ev: (ev["episode"], ev["event"] == "lost")):
        i, e = ev["module"], ev["episode"]
        # Lost in episode e: it took part in e (it was there at the start), not after; rejoined at e: from e on.
        part[i, e + 1 if ev["event"] == "lost" else e:] = ev["event"] == "rejoined"
    return part


def _runs(ranges) -> set[int]:
    return {e for first, last in ranges for e in range(first, last + 1)}


def check_run(run_dir: Path, events: list[dict], modules: int, episodes: int, shared: bool) -> dict:
    """What a storm asserts of its finished run in run_dir (events: faults.json's events)."""
    rows = results.read_metrics(run_dir / "metrics.csv")
    done = rows["episode"].tolist()
    part = took_part(events, modules, episodes)
    wrong = {}
    for i in range(modules):
        ckpt = checkpoint.load(run_dir, i)
        learned = _runs(ckpt.counters.get("learned", [])) if ckpt is not None else set()
        extra = sorted(e for e in learned if not part[i, e])
        if extra and not shared:
            wrong[i] = extra
    dx = rows["dx"]
    fifth = max(1, len(dx) // 5)
    return {"episodes_once": sorted(done) == list(range(episodes)) and len(set(done)) == len(done),
            "learned_only_taking_part": not wrong, "learned_outside": {str(i): v[:10] for i, v in wrong.items()},
            "gain": float(dx[-fifth:].mean() - dx[:fifth].mean()), "left": processes_mentioning(str(run_dir))}


def _kinds(events: list[dict]) -> dict[str, int]:
    kinds = {}
    for ev in events:
        name = "kill + restart" if ev["kind"] == "kill" and ev["duration"] else ev["kind"]
        kinds[name] = kinds.get(name, 0) + 1
    return kinds


def _stormy_run(stormy: Scenario, condition: str, seed: int, d: Path, options, follow, say) -> bool:
    """One stormy run into d, resumed after its coordinator kill; whether it finished."""
    try:
        try:
            launch_run(stormy, condition, seed=seed, run=0, out=d, options=options, progress=follow)
        except CoordinatorKilled:
            launch_run(stormy, condition, seed=seed, run=0, out=d, options=options, resume=True, progress=follow)
    except LaunchError as exc:
        say(f"storm, {condition}: failed: {str(exc).splitlines()[0]}")
        return False
    return True


def _checked(base: Scenario, condition: str, seed: int, rd: Path) -> dict:
    """A finished stormy run's checks, its events counted, and the clean run's gain beside its own."""
    from coordinator.engine.local import run_local

    n, episodes = base.robot.modules, base.episode.episodes
    happened = json.loads((rd / "faults.json").read_text())["events"]
    row = check_run(rd, happened, n, episodes, CONDITIONS[condition].shared)
    seen = Counter(ev["event"] for ev in happened)
    # did not rejoin: a restarted or continued module that never said Hello (lost for good, though the
    # plan said not).
    row.update(lost=seen["lost"], rejoined=seen["rejoined"], did_not_rejoin=seen["did not rejoin"])
    clean = run_local(base, condition, seed=seed).dx
    fifth = max(1, len(clean) // 5)
    row["clean_gain"] = float(clean[-fifth:].mean() - clean[:fifth].mean())
    return row


def run_storm(base: Scenario, conditions, count: int, seed: int, out: Path, options: "LaunchOptions",
              say=lambda text: None, progress=None) -> list[dict]:
    """One run per condition with `count` faults of the storm mix (the same plan for each); a row each."""
    from coordinator.progress import JournalProgress

    events = storm_events(np.random.default_rng([seed, 7]), count, base.robot.modules, base.episode.episodes,
                          base.episode.steps)
    stormy = replace(base, "faults", events=events)
    kinds = _kinds(events)
    rows = []
    for condition in conditions:
        d = out / f"storm-{condition}"
        say(f"storm of {len(events)} faults, {condition} ...")
        follow = None if progress is None else JournalProgress(results.run_dir(d, 0), progress)
        t0 = time.perf_counter()
        finished = _stormy_run(stormy, condition, seed, d, options, follow, say)
        row = {"condition": condition, "faults": len(events), "kinds": kinds, "finished": finished,
               "wall_s": round(time.perf_counter() - t0, 1)}
        if finished:
            row.update(_checked(base, condition, seed, results.run_dir(d, 0)))
        rows.append(row)
    return rows


def run_soak(base: Scenario, conditions, count: int, seed: int, out: Path, options: "LaunchOptions", period: float,
             say=lambda text: None, progress=None) -> tuple[list[dict], list[dict], list[str]]:
    """run_storm with every process of its runs sampled every period seconds into out/samples.jsonl: (the rows,
    each with the slopes and the leaks, the slopes per process, the leaks)."""
    from coordinator.faults.soak import Sampler, leaks, slopes

    with Sampler(out, out / "samples.jsonl", period, say) as sampler:
        rows = run_storm(base, conditions, count, seed, out, options, say, progress)
    fits = slopes(sampler.samples)
    leaked = leaks(fits)
    for row in rows:
        row.update(slopes=fits, leaks=leaked)
    return rows, fits, leaked


def storm_ok(row: dict) -> bool:
    return (row["finished"] and row["episodes_once"] and row["learned_only_taking_part"] and row["gain"] > 0
            and not row["left"])


def storm_table(rows: list[dict]) -> str:
    head = ("condition", "faults", "lost", "rejoined", "did not rejoin", "finished", "episodes once",
            "learned only taking part", "gain", "clean gain", "left", "wall s")
    body = []
    for r in rows:
        done = r["finished"]
        yes = lambda v: "-" if not done else ("yes" if v else "NO")  # noqa: E731
        body.append((r["condition"], str(r["faults"]), str(r.get("lost", "-")), str(r.get("rejoined", "-")),
                     str(r.get("did_not_rejoin", "-")), "yes" if done else "NO", yes(r.get("episodes_once")),
                     yes(r.get("learned_only_taking_part")),
                     f"{r['gain']:+.3f}" if done else "-", f"{r['clean_gain']:+.3f}" if done else "-",
                     str(len(r["left"])) if done else "-", f"{r['wall_s']:.1f}"))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    kinds = ", ".join(f"{k} {v}" for k, v in rows[0]["kinds"].items()) if rows else ""
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:], f"(the storm: {kinds})"])
