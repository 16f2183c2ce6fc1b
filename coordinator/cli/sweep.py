"""``dgaps sweep``: a grid of learning-rate settings, its learning runs, test trials and heat map.

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.runs.grid.run_sweep``. The runs, the resume check and the
test trials are ``dgaps experiment``'s, so ``--cluster`` works the same; the
report is ``coordinator.analysis.sweep``.

Layout of DIR: ``<scenario>/<setting>/<condition>/`` is a normal run
directory; ``experiment.json`` records every cell's settings (a resume into
runs made otherwise is refused); a DIR that holds one is refused unless
``--resume`` or ``--force``, as for ``dgaps experiment``; ``sweep.json``, ``sweep-heatmap.png`` and
``report.md`` sit at the top.
"""

import argparse
from pathlib import Path

from coordinator.cli.flags import add_cluster_argument, check_grid_flags, writable_dir
from scenarios.sweep import load_sweep, shipped_sweeps


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME",
                   help=f"sweep: a shipped name ({', '.join(shipped_sweeps())}) or a TOML file")
    p.add_argument("--runs", type=int, metavar="R", help="runs per cell (default: the sweep's)")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the sweep's)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: runs/<name>)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes (default: the number of cores)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed (default: the sweep's)")
    p.add_argument("--trials", type=int, metavar="K", help="test trials per learned policy (default: the sweep's)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the sweep in --out: finished runs are kept, missing ones run")
    again.add_argument("--force", action="store_true",
                       help="replace the sweep in --out: its cells, report and heat map are removed first")
    add_cluster_argument(p)


def main(args) -> int:
    from coordinator.runs.grid import run_sweep

    sweep = load_sweep(args.name)
    check_grid_flags(args)
    out = args.out or Path("runs") / sweep.name
    writable_dir(out)
    run_sweep(sweep, out, runs=args.runs or sweep.runs, episodes=args.episodes or sweep.episodes,
              seed=sweep.seed if args.seed is None else args.seed, trials=args.trials or sweep.trials,
              workers=args.workers, resume=args.resume, force=args.force, cluster=args.cluster)
    return 0
