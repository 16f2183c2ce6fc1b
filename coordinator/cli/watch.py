"""``dgaps watch DIR``: a finished run in the Rerun viewer: its recording, or one made from its recorded actions.

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.viz.sessions`` (and ``coordinator.viz.frames`` for
``--frames``). A run recorded with ``--rerun-save`` has
``run-<r>/recording.rrd``; a zenoh run recorded with ``--record-actions``
(or a local one) has what it takes to make one, which is then written there.
"""

import argparse
from pathlib import Path

from coordinator.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="run directory")
    p.add_argument("--run", type=int, default=0, metavar="R", help="which run (default: 0)")
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the recording to FILE.rrd; start no viewer")
    p.add_argument("--connect", metavar="ADDRESS", help="send it to the viewer at ADDRESS instead of spawning one")
    p.add_argument("--frames", type=Path, metavar="FILE.png",
                   help="draw frames of the recording with matplotlib (no viewer needed): the robot, dx, the faults")


def main(args) -> int:
    from coordinator.analysis.evaluation import open_run_dir
    from coordinator import results
    from coordinator.viz.recording import RUN_RECORDING, MissingSdk, Target, ViewerUnreachable
    from coordinator.viz.replay import ReplayError
    from coordinator.viz.sessions import open_in_viewer, record_run_dir

    rd = open_run_dir(args.dir)
    if args.run not in rd.runs:
        raise UserError(f"{args.dir}: no finished run {args.run} (have: {', '.join(map(str, rd.runs))})")
    run_dir = results.run_dir(args.dir, args.run)
    own = run_dir / RUN_RECORDING
    try:
        if args.save is not None or args.connect is not None or not own.is_file():
            target = Target(viewer=args.connect, save=args.save) if args.save or args.connect else Target(save=own)
            episodes = record_run_dir(rd.scenario, rd.seed, run_dir, target)
            print(f"recorded {episodes} episode(s) of {run_dir} from its actions"
                  + (f" to {target.save}" if target.save else "") + (f", sent to {args.connect}" if args.connect else ""))
        path = args.save or own
        if args.frames is not None:
            from coordinator.viz.frames import draw_frames

            print(f"written {draw_frames(path, args.frames)}")
        elif args.save is None and args.connect is None:
            open_in_viewer(path)
            print(f"opened {path} in the Rerun viewer")
    except (MissingSdk, ReplayError, ValueError, ViewerUnreachable) as exc:
        raise UserError(str(exc)) from None
    return 0
