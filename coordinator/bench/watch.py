"""``dgaps bench watch``: what watching a zenoh run in Rerun costs: wall time on and off, and the recording's size.

Core object: ``bench_watch``. It runs the same zenoh run (scenario,
condition, seed 0) unwatched and watched (the observer writing a recording
file), alternating, ``pairs`` times each, in one sequence, and says a row
per run as it finishes: its wall time (the launcher's, first process start
to last exit) and the coordinator's median episode; then the median watched
and unwatched times and their ratio, the recording's bytes per 1000
episodes, the CPU the observer spent logging an episode (what the
coordinator would add to every episode if it logged itself) and, beside it,
the coordinator's own part: encoding an episode of 60 exchange rounds.
"""

import re
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from coordinator.errors import UserError
from protocol import telemetry


def _encode_us(modules: int, steps: int, repeat: int = 1000) -> float:
    """CPU microseconds telemetry.encode takes for an episode of this size with 60 exchange rounds."""
    rounds = 60
    view = telemetry.EpisodeView(
        episode=1, alpha=0.01, beta=1.0, dx=0.5, moves=steps * modules, rounds=rounds,
        positions=np.zeros((steps + 1, modules, 2), dtype=np.int64), at=np.ones(steps + 1),
        states=np.zeros((steps + 1, modules), dtype=np.uint8), faces=np.full((modules, 4), -1),
        values=np.ones((rounds, modules)), converged=np.zeros((rounds, modules), dtype=bool))
    t0 = time.process_time()
    for _ in range(repeat):
        telemetry.encode(view)
    return 1e6 * (time.process_time() - t0) / repeat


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
    figures["coordinator_encode_us_per_episode"] = _encode_us(modules, sc.episode.steps)
    say(f"median wall: watched {on:.2f} s, unwatched {off:.2f} s, ratio {on / off:.3f}")
    say(f"the coordinator's part: {figures['coordinator_encode_us_per_episode']:.0f} us CPU to encode an episode "
        f"(and one put), beside the observer's logging below")
    say(f"recording: {per_1000 / 1e6:.1f} MB per 1000 episodes; the observer's logging: "
        f"{figures['observer_logging_cpu_ms_per_episode']:.2f} ms CPU an episode")
    return figures
