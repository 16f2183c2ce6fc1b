"""Drawing a robot configuration: the one picture ``dgaps render`` and the env's frames share.

Core objects: ``draw_frame`` (one configuration on a matplotlib axes: modules
as squares coloured by id, the ground as a grey band) and ``render`` (a
learned policy's test trial as a PNG strip of frames and an animated GIF:
the whole of ``dgaps render``). The frames are a test trial of
``coordinator.analysis.evaluation.play_trial`` (the engine's compiled rules,
final beta, the trial's own seeded streams), so trial k shows exactly what
``dgaps evaluate`` scored as trial k.
"""

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.patches import Rectangle

from coordinator.analysis.errors import AnalysisError

PER_ROW = 8
"""Frames per row of the PNG strip."""


def draw_frame(ax, cells: np.ndarray, t: int, xlim: tuple[int, int], ylim: tuple[int, int], ground: bool) -> None:
    """Clear ax and draw the modules at cells (N x 2 lattice coordinates) at time t in the given window."""
    n = len(cells)
    cmap = colormaps["tab20" if n <= 20 else "viridis"]
    ax.clear()
    if ground:
        ax.add_patch(Rectangle((xlim[0], ylim[0]), xlim[1] - xlim[0], -ylim[0], color="0.55", lw=0))
    for i, (x, y) in enumerate(cells):
        colour = cmap(i % 20) if n <= 20 else cmap(i / max(1, n - 1))
        ax.add_patch(Rectangle((x, y), 1, 1, facecolor=colour, edgecolor="k", lw=0.6))
        if n <= 30:
            ax.text(x + 0.5, y + 0.5, str(i), ha="center", va="center", fontsize=5)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"t = {t}, x {xlim[0]}..{xlim[1]}", fontsize=7)


def render(path: Path, *, run: int | None = None, steps: int | None = None, every: int = 5, trial: int = 0,
           seed: int | None = None, out: Path | None = None) -> tuple[Path, Path]:
    """Write the strip and the GIF of one policy's test trial; return their paths."""
    from matplotlib.animation import PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from coordinator.analysis.evaluation import open_run_dir, play_trial  # the engine, when a render is drawn

    rd = open_run_dir(path)
    run = rd.runs[0] if run is None else run
    if run not in rd.runs:
        raise AnalysisError(f"{path}: no finished run {run} (have: {', '.join(map(str, rd.runs))})")
    for name, v in (("--steps", steps), ("--every", every)):
        if v is not None and v < 1:
            raise AnalysisError(f"{name} must be at least 1, got {v}")
    if trial < 0 or (seed is not None and seed < 0):
        raise AnalysisError("--trial and --seed must be non-negative")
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
