"""What a byte buys: each condition's bytes on the wire per module per episode against what it learns.

Core objects: ``run_bytes`` (a condition's runs, from their
``wire-bytes.npy``), ``pareto`` (the conditions no other one beats on both
bytes and final dx) and ``frontier_figure`` (final dx, speed of learning and
non-gait count against bytes, log axis; the Pareto front drawn on the dx
panel). ``coordinator.analysis.report`` puts them in an experiment's report
whenever its runs counted bytes.

Bytes per module per episode are every exchange message of an episode, once
per link it crosses (``coordinator.engine.wire_bytes``), divided by the
robot's N modules, averaged over the run's episodes.
"""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from coordinator import results


def run_bytes(path: Path, runs: list[int], modules: int) -> np.ndarray | None:
    """runs x 2: each run's mean bytes per module per episode, and the same with parameter shares as deltas
    (None when a run has no byte counts: a zenoh run, or one made before they were kept)."""
    rows = []
    for r in runs:
        f = results.run_dir(path, r) / results.WIRE_FILE
        if not f.is_file():
            return None
        rows.append(np.load(f).mean(axis=0) / modules)
    return np.array(rows)


def pareto(cost: list[float], value: list[float]) -> list[bool]:
    """Whether each point is on the front: no other costs no more and gives no less, one of them strictly."""
    front = []
    for i, (c, v) in enumerate(zip(cost, value)):
        beaten = any(cj <= c and vj >= v and (cj < c or vj > v)
                     for j, (cj, vj) in enumerate(zip(cost, value)) if j != i)
        front.append(not beaten)
    return front


def frontier_figure(rows: list[dict], title: str, path: Path, save) -> None:
    """rows: label, bytes, dx (mean, se), speed (median), non_gait ((mean, se) or None), front.

    A condition that sends nothing cannot sit on a log axis: it is a dashed
    line across the panel, named at its right end."""
    fig = Figure(figsize=(8.5, 9.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    sent = [r for r in rows if r["bytes"] > 0]
    silent = [r for r in rows if r["bytes"] <= 0]
    x = np.array([r["bytes"] for r in sent])
    panels = (
        ("final smoothed dx (cells)", lambda r: r["dx"][0], lambda r: r["dx"][1]),
        ("speed: median episode to 90 % of max", lambda r: r["speed"], lambda r: 0.0),
        ("non-gait test trials (of 10)", lambda r: r["non_gait"][0] if r["non_gait"] else np.nan,
         lambda r: r["non_gait"][1] if r["non_gait"] else 0.0),
    )
    for ax, (ylabel, value, error) in zip(axes, panels):
        y = np.array([value(r) for r in sent])
        ax.errorbar(x, y, yerr=[error(r) for r in sent], fmt="o", ms=5, capsize=2, color="tab:blue")
        for r, xi, yi in zip(sent, x, y):
            ax.annotate(r["label"], (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=7)
        for r in silent:
            ax.axhline(value(r), ls="--", lw=1, color="tab:gray")
            ax.annotate(f"{r['label']} (no bytes)", (1.0, value(r)), xycoords=("axes fraction", "data"),
                        xytext=(-4, 3), textcoords="offset points", ha="right", fontsize=7, color="tab:gray")
        ax.set_xscale("log")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(alpha=0.3, which="both")
    front = sorted((r for r in sent if r["front"]), key=lambda r: r["bytes"])
    axes[0].plot([r["bytes"] for r in front], [r["dx"][0] for r in front], "-", color="tab:red", lw=1,
                 label="Pareto front (bytes, final dx)")
    axes[0].legend(fontsize=8, loc="lower right")
    axes[0].set_title(title, fontsize=10)
    axes[-1].set_xlabel("bytes on the wire per module per episode (log)")
    save(fig, path)
