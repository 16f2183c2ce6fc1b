"""``dgaps bench watch``: what watching a zenoh run in Rerun costs: wall time on and off, and the recording's size.

Core object: ``bench_watch``. It runs the same zenoh run (scenario,
condition, seed 0) unwatched and watched (the observer writing a recording
file), alternating, ``pairs`` times each, in one sequence, and says a row
per run as it finishes: its wall time (the launcher's, first process start
to last exit) and the coordinator's median episode; then the median watched
and unwatched times and their ratio, the recording's bytes per 1000
episodes, and the CPU the observer spent logging an episode (what the
coordinator would add to every episode if it logged itself).
"""

import re
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path

from coordinator.errors import UserError


def bench_watch(scenario: str, *, modules: int, episodes: int, condition: str, pairs: int,
                say: Callable[[str], None]) -> dict:
    from coordinator.processes.launcher import LaunchOptions, launch_run
    from coordinator.viz.observer import LOGGING_CPU
    from coordinator.viz.recording import Target, require_sdk
    from scenarios.loader import load, replace, resized

    require_sdk()
    try:
        sc = replace(resized(load(scenario), modules), "episode", episodes=episodes)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    walls: dict[bool, list[float]] = {False: [], True: []}
    sizes, logging_ms = [], []
    say(f"{sc.scenario.name}, {modules} modules, {condition}, {episodes} episodes of {sc.episode.steps} steps")
    say(f"{'run':>4} {'watched':>8} {'wall s':>8} {'episode ms':>11}")
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-watch-") as tmp:
        k = 0
        for _ in range(pairs):
            for watched in (False, True):
                out = Path(tmp) / f"run-{k}"
                rrd = out / "watched.rrd"
                options = LaunchOptions(watch=Target(save=rrd) if watched else None)
                res = launch_run(sc, condition, seed=0, run=0, out=out, options=options)
                walls[watched].append(res.wall_s)
                if watched:
                    sizes.append(rrd.stat().st_size)
                    last = (out / "run-0" / "logs" / "observer.log").read_text().strip().splitlines()[-1]
                    logging_ms.append(float(re.search(rf"{LOGGING_CPU} ([0-9.]+) ms", last).group(1)))
                say(f"{k:>4} {'yes' if watched else 'no':>8} {res.wall_s:>8.2f} {res.timing['episode_ms_median']:>11.1f}")
                k += 1
    on, off = statistics.median(walls[True]), statistics.median(walls[False])
    per_1000 = statistics.median(sizes) * 1000 / episodes
    figures = {"scenario": sc.scenario.name, "modules": modules, "condition": condition, "episodes": episodes,
               "pairs": pairs, "wall_s_off": walls[False], "wall_s_on": walls[True], "ratio": on / off,
               "recording_bytes": sizes, "recording_mb_per_1000_episodes": per_1000 / 1e6,
               "observer_logging_cpu_ms_per_episode": statistics.median(logging_ms)}
    say(f"median wall: watched {on:.2f} s, unwatched {off:.2f} s, ratio {on / off:.3f}")
    say(f"recording: {per_1000 / 1e6:.1f} MB per 1000 episodes; the observer's logging: "
        f"{figures['observer_logging_cpu_ms_per_episode']:.2f} ms CPU an episode")
    return figures
