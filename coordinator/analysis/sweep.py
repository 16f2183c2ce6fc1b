"""The report of a sweep: non-gait counts and final dx per (setting, scenario, condition), as heat maps.

Core objects: ``PATTERN`` (Table 5.1's pattern as bands of the non-gait
count), ``CellResult`` / ``collect`` (one cell's numbers from its run
directory), ``matches`` (does one setting give the pattern in one scenario),
``heatmap_figure`` (a PNG, matplotlib's Agg canvas) and ``write_sweep_report``
(DIR/sweep.json, DIR/sweep-heatmap.png, DIR/report.md).

Table 5.1's pattern, the question the shipped sweep asks: with 15 modules
dgaps is stuck in 10 of 10 trials, central in 0.1 and agreement on R and C in
1.1; with 20 modules dgaps 10, central 5 and agreement 6. As bands of the
mean non-gait count out of 10: "stuck" is at least 9, "low" at most 2.5,
"about half" from 2.5 to 7.5 (the thesis's 5 ± 1.7 and 6 ± 1.6 lie within).
A setting reproduces the pattern in a scenario when every condition of the
pattern falls in its band there. The bands are judged per scenario, because
the thesis itself used another rate at 20 modules than at 15.
"""

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from coordinator import results
from coordinator.analysis.statistics import mean_se
from protocol import files
from scenarios.conditions import ConditionName as C

BANDS = {"stuck": (9.0, 10.0), "low": (0.0, 2.5), "half": (2.5, 7.5)}
"""Band name -> (lowest, highest) mean non-gait count out of 10 trials, inclusive."""
PATTERN = {
    "locomotion-15": {C.DGAPS: "stuck", C.CENTRAL: "low", C.AGREE_RC: "low"},
    "locomotion-20": {C.DGAPS: "stuck", C.CENTRAL: "half", C.AGREE_RC: "half"},
}
"""Table 5.1 as bands: scenario -> condition -> band."""
HEATMAP_FILE = "sweep-heatmap.png"
SWEEP_FILE = "sweep.json"


@dataclass(frozen=True, slots=True)
class CellResult:
    """The numbers of one (scenario, setting, condition) cell."""

    scenario: str
    setting: str
    condition: str
    non_gait: float
    """Mean non-gait count over the cell's policies, scaled to 10 trials."""
    non_gait_se: float
    final_dx: float
    """Mean over runs of the last 100-episode smoothed dx."""
    final_dx_se: float


def collect(path: Path, scenario: str, setting: str, condition: str, runs: list[int]) -> CellResult:
    ev = json.loads((path / results.EVALUATION_FILE).read_text())
    stuck = [10.0 * p["stuck"] / ev["trials"] for p in ev["policies"] if p["run"] in runs]
    finals = [float(results.smoothed(results.read_metrics(results.run_dir(path, r) / "metrics.csv")["dx"])[-1])
              for r in runs]
    return CellResult(scenario, setting, condition, *mean_se(stuck), *mean_se(finals))


def matches(cells: list[CellResult], scenario: str, setting: str) -> bool | None:
    """Whether the setting gives Table 5.1's pattern in scenario (None: no pattern there, or a condition missing)."""
    want = PATTERN.get(scenario)
    got = {c.condition: c.non_gait for c in cells if c.scenario == scenario and c.setting == setting}
    if want is None or not set(want) <= set(got):
        return None
    return all(BANDS[band][0] <= got[cond] <= BANDS[band][1] for cond, band in want.items())


def heatmap_figure(cells: list[CellResult], settings: list[str], columns: list[tuple[str, str]], title: str,
                   path: Path) -> None:
    """Two heat maps side by side: mean non-gait count and final dx, settings as rows, (scenario, condition) as columns."""
    index = {(c.setting, c.scenario, c.condition): c for c in cells}
    ng = np.array([[index[s, sc, co].non_gait for sc, co in columns] for s in settings])
    dx = np.array([[index[s, sc, co].final_dx for sc, co in columns] for s in settings])
    fig = Figure(figsize=(4.0 + 1.5 * len(columns), 1.6 + 0.3 * len(settings)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    names = [f"{sc.removeprefix('locomotion-')} {co}" for sc, co in columns]
    marks = {sc: {s: matches(cells, sc, s) for s in settings} for sc, _ in columns}
    ylabels = [s + "".join(f"  [{sc.removeprefix('locomotion-')}: Table 5.1]" for sc in marks if marks[sc][s])
               for s in settings]
    for ax, data, label, cmap, vmax in ((axes[0], ng, "non-gait of 10 trials", "magma_r", 10.0),
                                        (axes[1], dx, "final smoothed dx (cells)", "viridis", None)):
        im = ax.imshow(data, cmap=cmap, vmin=0.0, vmax=vmax, aspect="auto")
        ax.set_xticks(range(len(columns)), names, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(settings)), ylabels if ax is axes[0] else [""] * len(settings), fontsize=7)
        top = vmax if vmax is not None else max(float(np.nanmax(data)), 1e-9)
        for (i, j), v in np.ndenumerate(data):
            ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=6,
                    color="white" if (v / top > 0.55) == (ax is axes[0]) else "black")
        ax.set_title(label, fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.6)
    fig.suptitle(title, fontsize=9)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def write_sweep_report(out: Path, name: str, description: str, cells: list[CellResult], settings: list[str],
                       columns: list[tuple[str, str]], runs: int, episodes: int, wall_s: float) -> Path:
    """sweep.json, the heat map and report.md; return report.md's path."""
    title = f"sweep {name}: {runs} run(s) x {episodes} episodes per cell"
    heatmap_figure(cells, settings, columns, title, out / HEATMAP_FILE)
    scenarios = list(dict.fromkeys(sc for sc, _ in columns))
    found = {sc: [s for s in settings if matches(cells, sc, s)] for sc in scenarios}
    data = {"name": name, "runs": runs, "episodes": episodes, "bands": BANDS, "pattern": PATTERN,
            "cells": [asdict(c) for c in cells], "reproduces_table_5_1": found}
    files.atomic_write_bytes(out / SWEEP_FILE, (json.dumps(data, indent=2) + "\n").encode())
    lines = [f"# Sweep {name}", "", description, "",
             f"{runs} run(s) x {episodes} episodes per cell; last invocation's wall time {wall_s:.0f} s.", "",
             f"![heat map]({HEATMAP_FILE})", "",
             "| setting | " + " | ".join(f"{sc} {co}: non-gait, dx" for sc, co in columns) + " |",
             "|---|" + "---|" * len(columns)]
    index = {(c.setting, c.scenario, c.condition): c for c in cells}
    for s in settings:
        lines.append(f"| {s} | " + " | ".join(
            f"{index[s, sc, co].non_gait:.1f}, {index[s, sc, co].final_dx:.2f}" for sc, co in columns) + " |")
    lines += ["", "Table 5.1's pattern (non-gait bands: stuck >= 9, low <= 2.5, about half 2.5..7.5):"]
    for sc in scenarios:
        if sc in PATTERN:
            want = ", ".join(f"{co} {band}" for co, band in PATTERN[sc].items())
            lines.append(f"- {sc} ({want}): " + (", ".join(found[sc]) if found[sc] else "no setting"))
    path = out / "report.md"
    files.atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
