"""``dgaps bench``: the engine's module-steps per second, per condition, and the env's.

A module-step is one module's decision and move. The first call compiles (or
loads the numba cache) and is not timed. The env lines time
``coordinator.env`` through its Python API under both schedules, random
actions drawn beforehand: an env step is one module's turn (sequential) or one
time step of every module (synchronous).
The engine and the env are imported when the command runs.
"""

import argparse
import time

from coordinator.cli.errors import UserError
from scenarios.conditions import CONDITIONS
from scenarios.loader import load


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--episodes", type=int, default=10000, metavar="N", help="episodes timed per condition (default: 10000)")
    p.add_argument("--condition", action="append", metavar="NAME",
                   help=f"condition to time; repeatable (default: every one: {', '.join(CONDITIONS)})")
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
    n, steps = scenario.robot.modules, scenario.episode.steps
    print(f"{scenario.scenario.name}: N = {n}, T = {steps}, {args.episodes} episodes per condition, one core")
    print(f"{'condition':<12} {'seconds':>8} {'module-steps/s':>15} {'episodes/s':>11}")
    for c in conditions:
        run_local(scenario, c, episodes=10)
        t = time.perf_counter()
        run_local(scenario, c, episodes=args.episodes)
        el = time.perf_counter() - t
        print(f"{c:<12} {el:8.2f} {args.episodes * steps * n / el:15,.0f} {args.episodes / el:11,.0f}")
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
