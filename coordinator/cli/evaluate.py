"""``dgaps evaluate``: test trials of every learned policy in a run directory (Table 5.1).

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.analysis.evaluation.evaluate_dir``.
"""

import argparse
from pathlib import Path

from coordinator.analysis.evaluation import EVALUATION_FILE, evaluate_dir, format_table


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="run directory (from dgaps run or one condition of dgaps experiment)")
    p.add_argument("--trials", type=int, default=10, metavar="K", help="test trials per learned policy (default: 10)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed of the trials' streams (default: the runs' seed)")


def main(args) -> int:
    ev = evaluate_dir(args.dir, trials=args.trials, seed=args.seed)
    print(format_table(ev))
    print(f"written to {args.dir / EVALUATION_FILE}")
    return 0
