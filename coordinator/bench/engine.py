"""``dgaps bench engine``: the engine's module-steps per second, per condition, and the env's.

Core objects: ``bench_engine`` (the table, line by line, and its figures),
``env_rate`` and ``OtherEngine`` (another checkout's engine in a child
process, for ``--against``). A module-step is one module's decision and
move. The first call of each condition compiles (or loads the numba cache)
and is not timed. Engine times are the process's CPU seconds: the engine
runs on one thread, and on a shared machine wall time would count the other
programs' work as well. On such a machine only ratios taken in one run mean
anything, so ``--against TREE`` times the engine of another checkout of the
project (say the commit before a change, from ``git worktree add``) beside
this one: the two run one after the other, condition by condition,
``--repeat`` times each, and the table gives both medians and their ratio.
The env lines time ``coordinator.env`` through its Python API under both
schedules, random actions drawn beforehand: an env step is one module's turn
(sequential) or one time step of every module (synchronous).
"""

import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from coordinator.errors import UserError
from scenarios.loader import load

WARMUP_EPISODES = 10
"""Untimed episodes of each condition first: the compile (or the numba cache's load)."""
# The child: the other tree first on sys.path; one "condition episodes" line in, CPU seconds out.
_CHILD = f"""
import sys, time
sys.path.insert(0, sys.argv[1])
from coordinator.engine.local import run_local
from scenarios.loader import load
scenario = load(sys.argv[2])
print("ready", flush=True)
for line in sys.stdin:
    condition, episodes = line.split()
    run_local(scenario, condition, episodes={WARMUP_EPISODES})
    t = time.process_time()
    run_local(scenario, condition, episodes=int(episodes))
    print(time.process_time() - t, flush=True)
"""


class OtherEngine:
    """The engine of the checkout at ``tree``, in a child process that times one condition per request."""

    def __init__(self, tree: Path, scenario: str):
        if not (tree / "coordinator" / "engine" / "local.py").is_file():
            raise UserError(f"--against {tree}: not a dgaps checkout with coordinator/engine/local.py")
        self._proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(tree.resolve()), scenario], cwd=tree,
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


def _seconds(scenario, condition: str, episodes: int) -> float:
    """CPU seconds of `episodes` episodes of the condition on this checkout's engine, after a warm-up."""
    from coordinator.engine.local import run_local

    run_local(scenario, condition, episodes=WARMUP_EPISODES)
    t = time.process_time()
    run_local(scenario, condition, episodes=episodes)
    return time.process_time() - t


def _conditions(scenario, name: str, conditions: list[str], episodes: int, repeat: int, against: Path | None,
                say: Callable[[str], None]) -> dict:
    """The engine's table: a line per condition, beside the other checkout's engine when against is given."""
    n, steps = scenario.robot.modules, scenario.episode.steps
    other = OtherEngine(against, name) if against is not None else None
    rows = {}
    try:
        say(f"{scenario.scenario.name}: N = {n}, T = {steps}, {episodes} episodes per condition, one core"
            + (f"; beside {against}, alternately, median of {repeat}" if other else ""))
        say(f"{'condition':<12} {'seconds':>8} {'module-steps/s':>15} {'episodes/s':>11}"
            + (f" {'other s':>8} {'speed-up':>9}" if other else ""))
        for c in conditions:
            ours, theirs = [], []
            for _ in range(repeat):
                ours.append(_seconds(scenario, c, episodes))
                if other:
                    theirs.append(other.seconds(c, episodes))
            el = statistics.median(ours)
            row = rows[c] = {"seconds": el, "module_steps_per_s": episodes * steps * n / el,
                             "episodes_per_s": episodes / el}
            line = f"{c:<12} {el:8.3f} {row['module_steps_per_s']:15,.0f} {row['episodes_per_s']:11,.0f}"
            if other:
                old = statistics.median(theirs)
                row.update(other_seconds=old, speed_up=old / el)
                line += f" {old:8.3f} {old / el:8.2f}x"
            say(line)
    finally:
        if other:
            other.close()
    return rows


def _env(scenario, episodes: int, say: Callable[[str], None]) -> dict | None:
    """The env's table (None, and a line saying why, when pettingzoo is not installed)."""
    try:
        import pettingzoo  # noqa: F401
    except ImportError:
        say("env: pettingzoo is not installed (pip install -e '.[env]')")
        return None
    say(f"PettingZoo env through its Python API, {episodes} episodes of random actions per schedule")
    say(f"{'schedule':<12} {'env steps/s':>11} {'module-steps/s':>15}")
    rows = {}
    for schedule in ("sequential", "synchronous"):
        calls, module_steps = env_rate(scenario, schedule, episodes)
        rows[schedule] = {"env_steps_per_s": calls, "module_steps_per_s": module_steps}
        say(f"{schedule:<12} {calls:11,.0f} {module_steps:15,.0f}")
    return rows


def bench_engine(name: str, *, episodes: int, conditions: list[str], against: Path | None = None, repeat: int = 1,
                 env_episodes: int = 0, say: Callable[[str], None] = print) -> dict:
    """Time the engine on scenario `name` (and the env when env_episodes), saying the table line by line.

    Returns the figures: scenario, sizes, the conditions' rows and the env's (None when not timed)."""
    scenario = load(name)
    figures = {"scenario": scenario.scenario.name, "modules": scenario.robot.modules, "steps": scenario.episode.steps,
               "episodes": episodes, "repeat": repeat, "against": None if against is None else str(against),
               "conditions": _conditions(scenario, name, conditions, episodes, repeat, against, say), "env": None}
    if env_episodes:
        figures["env"] = _env(scenario, env_episodes, say)
    return figures
