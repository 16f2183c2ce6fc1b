"""``dgaps bench``: the engine's module-steps per second, per condition, and the env's.

Core objects: ``main``, ``env_rate`` and ``OtherEngine`` (another checkout's
engine in a child process, for ``--against``). A module-step is one module's
decision and move. The first call of each condition compiles (or loads the
numba cache) and is not timed. Engine times are the process's CPU seconds:
the engine runs on one thread, and on a shared machine wall time would count
the other programs' work as well. On such a machine only ratios taken in one
run mean anything, so ``--against TREE`` times the engine of another
checkout of the project (say the commit before a change, from ``git
worktree add``) beside this one: the two run one after the other,
condition by condition, ``--repeat`` times each, and the table gives both
medians and their ratio. The env lines time
``coordinator.env`` through its Python API under both schedules, random
actions drawn beforehand: an env step is one module's turn (sequential) or one
time step of every module (synchronous).
The engine and the env are imported when the command runs.
"""

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from coordinator.cli.errors import UserError
from scenarios.conditions import CONDITIONS
from scenarios.loader import load

# The child: the other tree first on sys.path; one "condition episodes" line in, CPU seconds out.
_CHILD = """
import sys, time
sys.path.insert(0, sys.argv[1])
from coordinator.engine.local import run_local
from scenarios.loader import load
scenario = load(sys.argv[2])
print("ready", flush=True)
for line in sys.stdin:
    condition, episodes = line.split()
    run_local(scenario, condition, episodes=10)
    t = time.process_time()
    run_local(scenario, condition, episodes=int(episodes))
    print(time.process_time() - t, flush=True)
"""


class OtherEngine:
    """The engine of the checkout at ``tree``, in a child process that times one condition per request."""

    def __init__(self, tree: Path, scenario: str):
        self._proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(tree), scenario], cwd=tree,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self._proc.stdout.readline().strip() != "ready":
            self.close()
            raise UserError(f"--against {tree}: its engine did not start")

    def seconds(self, condition: str, episodes: int) -> float:
        self._proc.stdin.write(f"{condition} {episodes}\n")
        self._proc.stdin.flush()
        return float(self._proc.stdout.readline())

    def close(self) -> None:
        try:
            self._proc.stdin.close()
            self._proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            self._proc.kill()
            self._proc.wait(timeout=10)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--episodes", type=int, default=10000, metavar="N", help="episodes timed per condition (default: 10000)")
    p.add_argument("--condition", action="append", metavar="NAME",
                   help=f"condition to time; repeatable (default: every one: {', '.join(CONDITIONS)})")
    p.add_argument("--against", type=Path, metavar="TREE",
                   help="another checkout of dgaps (e.g. from git worktree add) whose engine is timed beside this one")
    p.add_argument("--repeat", type=int, default=1, metavar="K",
                   help="timings per condition and engine, median reported (default: 1)")
    p.add_argument("--env-episodes", type=int, default=20, metavar="N",
                   help="episodes of the PettingZoo env timed per schedule (default: 20; 0: none)")


def env_rate(scenario, schedule: str, episodes: int) -> tuple[float, float]:
    """(env steps/s, module-steps/s) of the PettingZoo env over `episodes` episodes of random actions."""
    import numpy as np

    from coordinator.env import parallel_env

    env = parallel_env(scenario=scenario, schedule=schedule)
    n, steps = len(env.possible_agents), env.max_cycles
    draws = np.random.default_rng(0).integers(9, size=(episodes, steps * n, n)).tolist()
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, 0))  # the first calls load the compiled rules
    calls = 0
    start = time.perf_counter()
    for e in range(episodes):
        obs, infos = env.reset(seed=0 if e == 0 else None)
        for row in draws[e]:
            if not env.agents:
                break
            if schedule == "sequential":
                active = infos[env.agents[0]]["active_agent"]
                actions = {active: row[0]}
            else:
                actions = dict(zip(env.agents, row))
            obs, rewards, terminations, truncations, infos = env.step(actions)
            calls += 1
    el = time.perf_counter() - start
    return calls / el, episodes * steps * n / el


def main(args) -> int:
    from coordinator.engine.local import run_local

    scenario = load(args.scenario)
    conditions = args.condition or list(CONDITIONS)
    for c in conditions:
        if c not in CONDITIONS:
            raise UserError(f"--condition {c}: not one of {', '.join(CONDITIONS)}")
    if args.env_episodes < 0:
        raise UserError(f"--env-episodes must be non-negative, got {args.env_episodes}")
    if args.episodes < 1 or args.repeat < 1:
        raise UserError("--episodes and --repeat must be at least 1")
    if args.against is not None and not (args.against / "coordinator" / "engine" / "local.py").is_file():
        raise UserError(f"--against {args.against}: not a dgaps checkout with coordinator/engine/local.py")
    n, steps = scenario.robot.modules, scenario.episode.steps

    def seconds(condition: str) -> float:
        run_local(scenario, condition, episodes=10)
        t = time.process_time()
        run_local(scenario, condition, episodes=args.episodes)
        return time.process_time() - t

    other = OtherEngine(args.against.resolve(), args.scenario) if args.against is not None else None
    try:
        print(f"{scenario.scenario.name}: N = {n}, T = {steps}, {args.episodes} episodes per condition, one core"
              + (f"; beside {args.against}, alternately, median of {args.repeat}" if other else ""))
        print(f"{'condition':<12} {'seconds':>8} {'module-steps/s':>15} {'episodes/s':>11}"
              + (f" {'other s':>8} {'speed-up':>9}" if other else ""))
        for c in conditions:
            ours, theirs = [], []
            for _ in range(args.repeat):
                ours.append(seconds(c))
                if other:
                    theirs.append(other.seconds(c, args.episodes))
            el = statistics.median(ours)
            line = f"{c:<12} {el:8.3f} {args.episodes * steps * n / el:15,.0f} {args.episodes / el:11,.0f}"
            if other:
                old = statistics.median(theirs)
                line += f" {old:8.3f} {old / el:8.2f}x"
            print(line, flush=True)
    finally:
        if other:
            other.close()
    if args.env_episodes:
        try:
            import pettingzoo  # noqa: F401
        except ImportError:
            print("env: pettingzoo is not installed (pip install -e '.[env]')")
            return 0
        print(f"PettingZoo env through its Python API, {args.env_episodes} episodes of random actions per schedule")
        print(f"{'schedule':<12} {'env steps/s':>11} {'module-steps/s':>15}")
        for schedule in ("sequential", "synchronous"):
            calls, module_steps = env_rate(scenario, schedule, args.env_episodes)
            print(f"{schedule:<12} {calls:11,.0f} {module_steps:15,.0f}")
    return 0
