"""Frames drawn from a recording's own data with matplotlib: what the viewer shows, where no viewer can run.

Core object: ``draw_frames`` (a recording file -> one PNG: the robot at a
few frames, each module coloured by its state as the viewer colours it,
and dx per episode with the fault events marked). The frames shown are
the run's first, the last before and the first after each loss, the first
of each episode a module rejoined in, and the last; what is drawn is what
``coordinator.viz.readback`` reads from the file.
"""

from pathlib import Path

import numpy as np

from coordinator.viz.readback import Readback, read
from coordinator.viz.recording import COLOURS, HALF
from protocol.telemetry import LOST, RESTARTED, STATES

PANELS = 6
"""Robot frames in the picture at most."""


def _chosen(back: Readback) -> list[int]:
    steps = sorted(back.frames)
    states = {s: back.frames[s][2] for s in steps}
    picks = [steps[0]]
    for before, after in zip(steps, steps[1:]):
        became = set(np.flatnonzero(states[after] != states[before]))
        if any(states[after][i] in (LOST, RESTARTED) for i in became):
            picks += [before, after]
    picks.append(steps[-1])
    picks = sorted(set(picks))
    if len(picks) > PANELS:
        picks = picks[:PANELS - 1] + [steps[-1]]
    while len(picks) < min(PANELS, len(steps)):
        gaps = np.diff(picks)
        k = int(np.argmax(gaps))
        picks.insert(k + 1, picks[k] + int(gaps[k]) // 2)
    return picks


def _robot(ax, back: Readback, step: int, xlim, ylim) -> None:
    from matplotlib.patches import Rectangle

    episode, centers, states = back.frames[step]
    ax.axhspan(ylim[0], -0.5, color="0.6", lw=0)
    for i, ((x, y), k) in enumerate(zip(centers, states)):
        ax.add_patch(Rectangle((x - HALF, y - HALF), 2 * HALF, 2 * HALF, lw=0.6, edgecolor="k",
                               facecolor=np.array(COLOURS[STATES[k]]) / 255))
        ax.text(x, y, str(i), ha="center", va="center", fontsize=6)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"episode {episode}, step {step - min(s for s, f in back.frames.items() if f[0] == episode)}",
                 fontsize=7)


def draw_frames(path: Path, png: Path) -> Path:
    """Draw the recording at path into png; png."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    back = read(path)
    if not back.frames:
        raise ValueError(f"{path}: no robot/modules frames on the step timeline")
    picks = _chosen(back)
    cells = np.concatenate([back.frames[s][1] for s in picks])
    xlim = (cells[:, 0].min() - 1, cells[:, 0].max() + 1)
    ylim = (-1.0, cells[:, 1].max() + 1)
    fig = Figure(figsize=(2.0 * len(picks), 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, len(picks), height_ratios=[1.2, 1])
    for k, step in enumerate(picks):
        _robot(fig.add_subplot(grid[0, k]), back, step, xlim, ylim)
    ax = fig.add_subplot(grid[1, :])
    dx = back.metrics.get("dx", {})
    ax.plot(sorted(dx), [dx[e] for e in sorted(dx)], lw=0.8, color="0.3", label="dx")
    smooth = back.metrics.get("dx_smoothed", {})
    ax.plot(sorted(smooth), [smooth[e] for e in sorted(smooth)], lw=1.5, color="tab:blue", label="dx, smoothed")
    for episode, _, level, text in back.events:
        what = text.split(",")[0]
        colour = COLOURS["lost"] if what == "lost" else COLOURS["restarted"] if what == "rejoined" else None
        if colour is not None:
            ax.axvline(episode, color=np.array(colour) / 255, lw=1.2)
            ax.text(episode, ax.get_ylim()[1], f" {text.split(', episode')[0]}", fontsize=6, va="top", rotation=90)
    ax.set_xlabel("episode")
    ax.set_ylabel("dx (cells)")
    handles = [Patch(color=np.array(c) / 255, label=name) for name, c in COLOURS.items()]
    ax.legend(handles=ax.get_legend_handles_labels()[0] + handles, fontsize=6, ncol=4, loc="lower right")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    return png
