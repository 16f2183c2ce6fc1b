"""A storm of faults over one long run: the seeded plan, and the checks read from the run's own files.

Core objects: ``STORM_KINDS`` (the mix), ``storm_events`` (K faults as
``[[faults.events]]`` tables, drawn from a ``numpy.random.Generator``),
``took_part`` (the episodes each module took part in, from the run's fault
events) and ``check_run`` (what ``dgaps faults --storm`` asserts of a
finished run).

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

from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.processes.launcher import processes_mentioning
from module_node import checkpoint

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
