"""``dgaps render``: a learned policy's gait as a PNG strip of frames and an animated GIF.

Core objects: ``add_arguments``, ``render`` and ``main``; each frame is
``coordinator.analysis.drawing.draw_frame``.
The frames are a test trial of ``coordinator.analysis.evaluation.play_trial`` (the
engine's compiled rules, final beta, the trial's own seeded streams), so
``--trial k`` shows exactly what ``dgaps evaluate`` scored as trial k.
matplotlib and the engine are imported when the command runs.
"""

import argparse
from pathlib import Path

from coordinator.errors import UserError

PER_ROW = 8
"""Frames per row of the PNG strip."""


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


def render(path: Path, *, run: int | None = None, steps: int | None = None, every: int = 5, trial: int = 0,
           seed: int | None = None, out: Path | None = None) -> tuple[Path, Path]:
    """Write the strip and the GIF of one policy's test trial; return their paths."""
    from matplotlib.animation import PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from coordinator.analysis.drawing import draw_frame
    from coordinator.analysis.evaluation import open_run_dir, play_trial

    rd = open_run_dir(path)
    run = rd.runs[0] if run is None else run
    if run not in rd.runs:
        raise UserError(f"{path}: no finished run {run} (have: {', '.join(map(str, rd.runs))})")
    for name, v in (("--steps", steps), ("--every", every)):
        if v is not None and v < 1:
            raise UserError(f"{name} must be at least 1, got {v}")
    if trial < 0 or (seed is not None and seed < 0):
        raise UserError("--trial and --seed must be non-negative")
    times, frames = play_trial(rd.scenario, rd.theta(run), seed=rd.seed if seed is None else seed,
                               run=run, trial=trial, steps=steps, every=every)
    ground = rd.scenario.robot.ground
    xlim = (int(frames[..., 0].min()) - 1, int(frames[..., 0].max()) + 2)
    ylim = (-1 if ground else int(frames[..., 1].min()) - 1, int(frames[..., 1].max()) + 2)
    # The strip's panels follow the robot with one window width, so a long walk stays legible.
    lo, hi = frames[..., 0].min(axis=1), frames[..., 0].max(axis=1) + 1
    span = int((hi - lo).max()) + 2
    follow = [(int(a) - (span - int(b - a)) // 2, int(a) - (span - int(b - a)) // 2 + span) for a, b in zip(lo, hi)]
    png = out if out is not None else Path(path) / f"render-run-{run}.png"
    png = png if png.suffix == ".png" else png.with_name(png.name + ".png")
    gif = png.with_suffix(".gif")
    png.parent.mkdir(parents=True, exist_ok=True)

    k = len(frames)
    cols = min(PER_ROW, k)
    rows = -(-k // cols)
    w = span / (ylim[1] - ylim[0])
    strip = Figure(figsize=(cols * 1.6 * max(w, 0.5), rows * 1.6 + 0.4), layout="constrained")
    FigureCanvasAgg(strip)
    axes = strip.subplots(rows, cols, squeeze=False).ravel()
    for ax, t, cells, window in zip(axes, times, frames, follow):
        draw_frame(ax, cells, int(t), window, ylim, ground)
    for ax in axes[k:]:
        ax.set_axis_off()
    strip.suptitle(f"{rd.scenario.scenario.name} {rd.condition}, run {run}, trial {trial}: "
                   f"dx = {frames[-1, :, 0].mean() - frames[0, :, 0].mean():.2f} in {int(times[-1])} steps", fontsize=9)
    strip.savefig(png, dpi=110)

    # The animation keeps one fixed view, so the walk itself shows.
    aspect = (xlim[1] - xlim[0]) / (ylim[1] - ylim[0])
    anim = Figure(figsize=(min(12.0, max(3.0, 3.0 * aspect)), 3.0 if aspect > 1 else 4.0), layout="constrained")
    FigureCanvasAgg(anim)
    ax = anim.subplots()
    writer = PillowWriter(fps=4)
    with writer.saving(anim, str(gif), dpi=90):
        for t, cells in zip(times, frames):
            draw_frame(ax, cells, int(t), xlim, ylim, ground)
            writer.grab_frame()
    return png, gif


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
    png, gif = render(args.dir, run=args.run, steps=args.steps, every=args.every, trial=args.trial,
                      seed=args.seed, out=args.out)
    print(f"written {png} and {gif}")
    return 0
