"""Learning beside a lying module: every lie x scheme x defence in the engine, over seeds, as one table.

Core objects: ``SCHEMES`` (the conditions and the defences each can use),
``cells`` (every (scheme, lie, defence) of a study), ``lie_scenario`` (the
scenario of one cell), ``lie_study`` (the runs, seed after seed over every
cell, a JSON line each as it finishes, the ones already in the directory
skipped), ``read_rows``, ``study_table``, ``study_figure`` and
``write_report`` (the table, the settings and the plot as files).

One module of the robot lies from the first episode to the last
(``module_node.lies``; the middle one of the start configuration, so it has
the most neighbours); ``none`` is the honest run. A cell's figure is the
final smoothed dx (the mean of the last ``results.WINDOW`` episodes), its
mean and standard deviation over the seeds; its cost, the engine's seconds
per run. The defences are the scenario's ``agreement.bounds`` (a reward no
episode allows is rejected) and ``agreement.trim`` (the trimmed rule);
central learns from the coordinator's sum and the true dx, so only a lie in
the counters reaches it, and neither defence applies to it or to gossip.
params-agree agrees on the reward as agree-end does (with its defences),
then averages theta with its neighbours: the liar's theta, learned from its
lie, takes part as any module's.

The seeds go round the cells (every cell's seed 0, then every cell's seed
1, ...), so a study stopped early has every cell with the same number of
seeds. A study is resumable: each run's row is one line of
``CELLS_FILE``, stamped with the digest of the scenario it ran (episodes
included); run again with the same directory, the study runs only what is
not there, and refuses a directory whose rows were made with another
scenario.
"""

import hashlib
import json
import statistics
import time
from pathlib import Path

from coordinator import results
from coordinator.analysis.errors import AnalysisError
from protocol import files
from scenarios.conditions import LIES
from scenarios.loader import Scenario, replace

SCHEMES = {"central": ("none",), "agree-end": ("none", "bounds", "trim"), "agree-rc": ("none", "bounds", "trim"),
           "flood-id": ("none", "bounds", "trim"), "gossip": ("none",), "params-agree": ("none", "bounds", "trim")}
"""Each scheme and the defences it can use."""
HONEST = "none"
DEFENCE_SETTINGS = {"none": {}, "bounds": {"bounds": True}, "trim": {"trim": True}}
CELLS_FILE = "cells.jsonl"
REPORT_FILE = "lie-study.md"
PLOT_FILE = "lie-study.png"


class SettingsDiffer(AnalysisError):
    """The study's directory holds rows of another scenario."""


def settings_digest(scenario: Scenario) -> str:
    """What every run of a study depends on besides its cell and seed (the frozen dataclasses' repr)."""
    return hashlib.sha256(repr(scenario).encode()).hexdigest()[:16]


def liar_of(scenario: Scenario) -> int:
    """The middle module of the start configuration (filled row by row from the bottom-left)."""
    n, w = scenario.robot.modules, scenario.robot.width
    return min(n - 1, (n // w // 2) * w + w // 2)


def cells(schemes=tuple(SCHEMES)) -> list[tuple[str, str, str]]:
    """(scheme, lie, defence) of a study: every lie and the honest run, with every defence the scheme can use."""
    return [(c, lie, d) for c in schemes for lie in (HONEST, *LIES) for d in SCHEMES[c]]


def lie_scenario(base: Scenario, lie: str, defence: str) -> Scenario:
    """base with its middle module lying (lie) for the whole run, and the defence."""
    s = replace(base, "agreement", **DEFENCE_SETTINGS[defence])
    events = [] if lie == HONEST else [{"kind": "lie", "module": liar_of(base), "episode": 0, "what": lie}]
    return replace(s, "faults", events=events)


def todo_of(base: Scenario, schemes, seeds, out: Path) -> list[tuple[int, str, str, str]]:
    """(seed, scheme, lie, defence) of every run not yet in out (seeds outer); SettingsDiffer if out is another's."""
    digest = settings_digest(base)
    rows = read_rows(out)
    other = [r for r in rows if r.get("settings") != digest]
    if other:
        raise SettingsDiffer(f"{out / CELLS_FILE} holds runs of another scenario or episode count "
                             f"(settings {other[0].get('settings')}, this study's {digest}): give another --out")
    done = {(r["seed"], r["condition"], r["lie"], r["defence"]) for r in rows}
    return [(seed, *cell) for seed in seeds for cell in cells(schemes) if (seed, *cell) not in done]


def lie_study(base: Scenario, schemes, seeds, out: Path, progress=None, say=lambda text: None) -> list[dict]:
    """Every cell for every seed not yet in out/cells.jsonl, appended to it as each run ends; all its rows."""
    from coordinator.engine.local import run_local

    out.mkdir(parents=True, exist_ok=True)
    path = out / CELLS_FILE
    todo = todo_of(base, schemes, seeds, out)
    digest = settings_digest(base)
    per_seed = len(cells(schemes))
    if len(todo) < per_seed * len(seeds):
        say(f"lie study: {per_seed * len(seeds) - len(todo)} of {per_seed * len(seeds)} runs already in {path}")
    for k, (seed, condition, lie, defence) in enumerate(todo):
        t0 = time.process_time()
        run = run_local(lie_scenario(base, lie, defence), condition, seed=seed,
                        progress=None if progress is None else progress.episodes)
        row = {"condition": condition, "lie": lie, "defence": defence, "seed": seed,
               "final_dx": float(run.dx[-results.WINDOW:].mean()), "cpu_s": time.process_time() - t0,
               "settings": digest}
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if k + 1 == len(todo) or todo[k + 1][0] != seed:
            say(f"lie study: seed {seed} done ({per_seed} cells)")
    return read_rows(out)


def read_rows(out: Path) -> list[dict]:
    """The rows in out/cells.jsonl (none if there is no such file); a last line cut short by a kill is dropped."""
    path = out / CELLS_FILE
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.splitlines()
    rows = []
    for k, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if k != len(lines) - 1:
                raise AnalysisError(f"{path}: line {k + 1} is not JSON") from None
    if text and not text.endswith("\n"):  # killed while writing: the next row must start a line of its own
        files.atomic_write_bytes(path, "".join(json.dumps(r) + "\n" for r in rows).encode())
    return rows


def _cell(rows: list[dict]) -> str:
    if not rows:
        return "-"
    v = [r["final_dx"] for r in rows]
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{statistics.mean(v):.2f} ± {sd:.2f}"


def study_table(rows: list[dict]) -> str:
    """A line per (scheme, defence): the final smoothed dx, mean ± sd over the seeds, per lie; CPU s per run."""
    head = ("scheme", "defence", "seeds", *(lie for lie in (HONEST, *LIES)), "cpu s/run")
    body = [(condition, d, str(len({r["seed"] for r in mine})),
             *(_cell([r for r in mine if r["lie"] == lie]) for lie in (HONEST, *LIES)),
             f"{statistics.mean(r['cpu_s'] for r in mine):.1f}")
            for (condition, d), mine in _rows_of_table(rows)]
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(x.ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:],
                      "(final smoothed dx, mean ± sd over the seeds; 'none': no module lies; the liar is the middle "
                      "module, lying from the first episode to the last)"])


def _rows_of_table(rows: list[dict]):
    """((scheme, defence), its rows) in SCHEMES' order, for every pair with rows."""
    for condition, defences in SCHEMES.items():
        for d in defences:
            mine = [r for r in rows if r["condition"] == condition and r["defence"] == d]
            if mine:
                yield (condition, d), mine


def study_figure(rows: list[dict], title: str, path: Path) -> None:
    """Final smoothed dx per (scheme, defence), a bar per lie (mean, sd over the seeds as the error bar); a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups = list(_rows_of_table(rows))
    lies = (HONEST, *LIES)
    fig = Figure(figsize=(max(8.0, 0.9 * len(groups) + 2), 4.2), layout="constrained")
    ax = fig.subplots()
    width = 0.8 / len(lies)
    for k, lie in enumerate(lies):
        values = [[r["final_dx"] for r in mine if r["lie"] == lie] for _, mine in groups]
        mean = [statistics.mean(v) if v else float("nan") for v in values]
        sd = [statistics.stdev(v) if len(v) > 1 else 0.0 for v in values]
        ax.bar([g + (k - (len(lies) - 1) / 2) * width for g in range(len(groups))], mean, width, yerr=sd,
               capsize=2, label="no lie" if lie == HONEST else lie)
    ax.set_xticks(range(len(groups)), [f"{c}\n{d}" for (c, d), _ in groups], fontsize=8)
    ax.set_ylabel(f"final dx, smoothed over {results.WINDOW} episodes")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=len(lies), loc="best", title="what the liar shares", title_fontsize=8)
    ax.set_title(title, fontsize=10)
    FigureCanvasAgg(fig)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def write_report(base: Scenario, rows: list[dict], out: Path, command: str) -> tuple[Path, Path]:
    """out/lie-study.md (the settings, the command and the table) and out/lie-study.png; their paths."""
    seeds = sorted({r["seed"] for r in rows})
    title = (f"{base.scenario.name}: {base.robot.modules} modules, T = {base.episode.steps}, "
             f"{base.episode.episodes} episodes, {len(seeds)} seeds, module {liar_of(base)} lies")
    cpu = sum(r["cpu_s"] for r in rows)
    text = (f"# Lie study\n\n{title}.\n\n```sh\n{command}\n```\n\n{len(rows)} runs, {cpu / 3600:.2f} CPU hours "
            f"in the engine; the rows: {CELLS_FILE}; the plot: {PLOT_FILE}.\n\n```\n{study_table(rows)}\n```\n")
    report = out / REPORT_FILE
    files.atomic_write_bytes(report, text.encode())
    plot = out / PLOT_FILE
    study_figure(rows, title, plot)
    return report, plot
