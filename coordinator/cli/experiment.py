"""``dgaps experiment``: a named experiment's learning runs, test trials and report.

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.runs.grid.run_experiment`` (the cells, their runs on a process
pool or a Dask cluster, their test trials, the report). A DIR that holds an
experiment (its ``experiment.json``) is refused unless ``--resume`` (a run
whose run-<r>/metrics.csv exists is not run again) or ``--force`` (the old
cells, report and figures are removed first).

The runs room, the analysis (scipy, matplotlib) and numpy are imported when
the command runs, so that ``dgaps experiment --help`` stays fast.
"""

import argparse
from pathlib import Path

from coordinator.cli.flags import add_cluster_argument, check_grid_flags, writable_dir
from scenarios.experiment import load_experiment, shipped_experiments


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME",
                   help=f"experiment: a shipped name ({', '.join(shipped_experiments())}) or a TOML file")
    p.add_argument("--runs", type=int, metavar="R", help="runs per condition (default: the experiment's)")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the experiment's)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: runs/<name>)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes (default: the number of cores)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed (default: the experiment's)")
    p.add_argument("--trials", type=int, metavar="K", help="test trials per learned policy (default: the experiment's)")
    p.add_argument("--tensorboard", type=Path, metavar="DIR",
                   help="also write TensorBoard event files, DIR/<scenario>/<label>/run-<r> (needs the tensorboard extra)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the experiment in --out: finished runs are kept, missing ones run")
    again.add_argument("--force", action="store_true",
                       help="replace the experiment in --out: its cells, report and figures are removed first")
    add_cluster_argument(p)


def main(args) -> int:
    from coordinator.analysis import tensorboard
    from coordinator.runs.grid import run_experiment

    exp = load_experiment(args.name)
    check_grid_flags(args)
    if args.tensorboard:
        tensorboard.require_writer()
    out = args.out or Path("runs") / exp.name
    writable_dir(out)
    run_experiment(exp, out, runs=args.runs or exp.runs, episodes=args.episodes,
                   seed=exp.seed if args.seed is None else args.seed, trials=args.trials or exp.trials,
                   workers=args.workers, tensorboard_dir=args.tensorboard, resume=args.resume, force=args.force,
                   cluster=args.cluster)
    return 0
