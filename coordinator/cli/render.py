"""``dgaps render``: a learned policy's gait as a PNG strip of frames and an animated GIF.

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.analysis.drawing.render``: ``--trial k`` shows exactly what
``dgaps evaluate`` scored as trial k; with ``--rerun`` or ``--rerun-save``
a trial of every finished run goes to the Rerun viewer instead
(``coordinator.viz.sessions.record_trials``). matplotlib and the engine are
imported when the command runs.
"""

import argparse
from pathlib import Path

from coordinator.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="run directory")
    p.add_argument("--run", type=int, metavar="R", help="which run's policy (default: the first finished run)")
    p.add_argument("--steps", type=int, metavar="N", help="steps to play (default: 2T)")
    p.add_argument("--every", type=int, default=5, metavar="K", help="one frame every K steps (default: 5)")
    p.add_argument("--trial", type=int, default=0, metavar="K", help="which test trial's random streams (default: 0)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed of the trial's streams (default: the runs' seed)")
    p.add_argument("--rerun", nargs="?", const="spawn", metavar="ADDRESS",
                   help="log a test trial of every finished run's policy (or --run's) to a Rerun viewer, side by side "
                        "on one step timeline, instead of the PNG and GIF (spawn one, or send to ADDRESS)")
    p.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="with or without --rerun: write that recording")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help="the PNG strip; the GIF goes beside it with .gif (default: DIR/render-run-<r>.png)")


def _rerun(args) -> int:
    from coordinator.analysis.evaluation import open_run_dir
    from coordinator.viz.recording import MissingSdk, Target, ViewerUnreachable
    from coordinator.viz.sessions import record_trials

    rd = open_run_dir(args.dir)
    runs = list(rd.runs) if args.run is None else [args.run]
    if not set(runs) <= set(rd.runs):
        raise UserError(f"{args.dir}: no finished run {args.run} (have: {', '.join(map(str, rd.runs))})")
    try:
        record_trials(args.dir, runs, Target(viewer=args.rerun, save=args.rerun_save), steps=args.steps,
                      trial=args.trial, seed=args.seed)
    except (MissingSdk, ValueError, ViewerUnreachable) as exc:
        raise UserError(str(exc)) from None
    print(f"logged trial {args.trial} of run(s) {', '.join(map(str, runs))}"
          + (f" to {args.rerun_save}" if args.rerun_save else ""))
    return 0


def main(args) -> int:
    if args.rerun is not None or args.rerun_save is not None:
        return _rerun(args)
    from coordinator.analysis.drawing import render

    png, gif = render(args.dir, run=args.run, steps=args.steps, every=args.every, trial=args.trial,
                      seed=args.seed, out=args.out)
    print(f"written {png} and {gif}")
    return 0
