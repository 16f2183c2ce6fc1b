"""Drawing a robot configuration: the one picture ``dgaps render`` and the env's frames share.

Core object: ``draw_frame`` (one configuration on a matplotlib axes: modules
as squares coloured by id, the ground as a grey band).
"""

import numpy as np
from matplotlib import colormaps
from matplotlib.patches import Rectangle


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
