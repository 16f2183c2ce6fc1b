"""``dgaps bench``: the engine's module-steps per second, per condition.

A module-step is one module's decision and move. The first call compiles (or
loads the numba cache) and is not timed.
"""

import argparse
import time

from coordinator.engine.local import run_local
from scenarios.conditions import CONDITIONS
from scenarios.loader import load


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--episodes", type=int, default=10000, metavar="N", help="episodes timed per condition (default: 10000)")
    p.add_argument("--condition", action="append", metavar="NAME",
                   help=f"condition to time; repeatable (default: every one the engine has: {', '.join(CONDITIONS)})")


def main(args) -> int:
    from coordinator.cli.main import UserError

    scenario = load(args.scenario)
    conditions = args.condition or list(CONDITIONS)
    for c in conditions:
        if c not in CONDITIONS:
            raise UserError(f"--condition {c}: not one of {', '.join(CONDITIONS)}")
    n, steps = scenario.robot.modules, scenario.episode.steps
    print(f"{scenario.scenario.name}: N = {n}, T = {steps}, {args.episodes} episodes per condition, one core")
    print(f"{'condition':<12} {'seconds':>8} {'module-steps/s':>15} {'episodes/s':>11}")
    for c in conditions:
        run_local(scenario, c, episodes=10)
        t = time.perf_counter()
        run_local(scenario, c, episodes=args.episodes)
        el = time.perf_counter() - t
        print(f"{c:<12} {el:8.2f} {args.episodes * steps * n / el:15,.0f} {args.episodes / el:11,.0f}")
    return 0
