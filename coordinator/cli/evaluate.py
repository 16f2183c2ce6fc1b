"""``dgaps evaluate``: test trials of every learned policy in a run directory (Table 5.1).

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.analysis.evaluation.evaluate_dir`` (imported when the command
runs: it compiles the engine's kernels).
"""

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="run directory (from dgaps run or one condition of dgaps experiment)")
    p.add_argument("--trials", type=int, default=10, metavar="K", help="test trials per learned policy (default: 10)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed of the trials' streams (default: the runs' seed)")


def main(args) -> int:
    from coordinator import results
    from coordinator.analysis.evaluation import evaluate_dir, format_table, open_run_dir
    from coordinator.progress import Progress

    policies = len(open_run_dir(args.dir).runs)
    bar = Progress(policies * max(args.trials, 0), "evaluate", unit="trial")
    try:
        ev = evaluate_dir(args.dir, trials=args.trials, seed=args.seed, progress=bar.update)
    finally:
        bar.close()
    print(format_table(ev))
    print(f"written to {args.dir / results.EVALUATION_FILE}")
    return 0
