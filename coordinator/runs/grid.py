"""An experiment's or a sweep's cells: their runs (on a process pool or a Dask cluster), test trials and report.

Core objects: ``Cell`` (one (scenario, condition) with its run directory and
resolved scenario), ``experiment_cells`` and ``sweep_cells`` (the cells of
each kind of grid), ``run_cells`` (the missing runs of cells, then each
cell's summary and test trials), ``run_experiment`` and ``run_sweep`` (the
whole of ``dgaps experiment`` and ``dgaps sweep`` once their flags are
read).

Layout of DIR: ``<scenario>/<label>/`` is a normal run directory (``dgaps
run``'s files, plus evaluation.json); an experiment's label is its
condition's, a sweep's ``<setting>/<condition>``. ``experiment.json``
records every cell's condition, seed and settings (``coordinator.runs.claim``:
a DIR that holds one is refused unless resume, checked against it, or force,
which clears it first); the report's files sit at the top (see
``coordinator.analysis.report`` and ``coordinator.analysis.sweep``). The
engine, the analysis (scipy, matplotlib) and numpy are imported inside the
functions that use them.
"""

import json
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator.runs.claim import GridManifest, claim_out
from coordinator.runs.local import run_local_runs
from coordinator.runs.summary import summarize
from scenarios.experiment import EXPERIMENT_DIR, Condition, Experiment
from scenarios.loader import Scenario, replace, shown_source
from scenarios.sweep import SWEEP_DIR, Sweep


@dataclass(frozen=True, slots=True)
class Cell:
    """One (scenario, condition) of an experiment."""

    scenario: Scenario
    """The scenario with the condition's overrides and the episode budget applied."""
    condition: Condition
    """The labelled condition."""
    path: Path
    """Its run directory, DIR/<scenario>/<label>."""

    @property
    def key(self) -> str:
        return f"{self.scenario.scenario.name}/{self.condition.label}"


def experiment_cells(exp: Experiment, out: Path, episodes: int | None) -> list[Cell]:
    return [
        Cell(exp.scenario_for(s, c, episodes), c, out / s.scenario.name / c.label)
        for s in exp.scenarios
        for c in exp.conditions
    ]


def sweep_cells(sweep: Sweep, out: Path, episodes: int) -> list[Cell]:
    cells = []
    for scenario in sweep.scenarios:
        for setting in sweep.settings:
            overrides = setting.overrides_for(scenario)
            s = scenario
            for section, values in overrides.items():
                s = replace(s, section, **values)
            s = replace(s, "episode", episodes=episodes)
            for condition in sweep.conditions:
                label = f"{setting.label}/{condition}"
                cells.append(Cell(s, Condition(label, condition, overrides), out / scenario.scenario.name / label))
    return cells


def manifest(cells: list[Cell], seed: int, what: str, record: dict) -> GridManifest:
    """The grid's manifest claim: every cell's condition, seed and settings, beside record."""
    return GridManifest({c.key: {"condition": c.condition.condition, "seed": seed, "settings": c.scenario.to_dict()}
                         for c in cells}, what, record)


def _run_cell(cell: Cell, missing: list[int], wanted: list[int], seed: int, workers: int | None,
              cluster: str | None, cluster_wall: float, origin: dict | None) -> None:
    """The cell's missing runs on a process pool (unless a cluster ran them), then its tables and summary."""
    from coordinator import results

    t = time.perf_counter()
    cell.path.mkdir(parents=True, exist_ok=True)
    if missing and cluster is None:
        run_local_runs(cell.scenario, cell.condition.condition, seed, missing, cell.path, workers, label=cell.key)
    results.assemble(cell.path, wanted)
    summarize(cell.path, cell.scenario, cell.condition.condition, seed, wanted,
              time.perf_counter() - t + cluster_wall, "local",
              {**(origin or {}), "label": cell.condition.label, "overrides": cell.condition.overrides,
               "runs_this_time": missing, **({"cluster": cluster} if cluster is not None else {})})


def run_cells(cells: list[Cell], *, runs: int, seed: int, trials: int, workers: int | None,
              cluster: str | None = None, origin: dict | None = None, tensorboard_dir: Path | None = None) -> None:
    """Run what is missing of runs 0..runs-1 in every cell, then summarize and evaluate each cell.

    cluster: a Dask scheduler address or 'local' (coordinator.runs.cluster), where
    every missing (cell, run) is one task; None: each cell's runs on a process
    pool. origin goes into every cell's summary.json (which experiment or sweep).
    """
    from coordinator import results
    from coordinator.analysis import tensorboard
    from coordinator.analysis.evaluation import evaluate_dir
    from coordinator.analysis.statistics import mean_se
    from coordinator.runs.cluster import RunTask, run_on_cluster

    wanted = list(range(runs))
    todo = {c.key: [r for r in wanted if r not in results.finished_runs(c.path)] for c in cells}
    cluster_wall = 0.0
    if cluster is not None:
        t = time.perf_counter()
        run_on_cluster([RunTask(c.scenario, c.condition.condition, seed, r, c.path) for c in cells for r in todo[c.key]],
                       cluster, workers, label=f"{len(cells)} cells")
        cluster_wall = time.perf_counter() - t
    for i, cell in enumerate(cells, start=1):
        missing = todo[cell.key]
        print(f"[{i}/{len(cells)}] {cell.key} ({cell.condition.condition}): "
              f"{len(missing)} run(s) to do, {runs - len(missing)} done", flush=True)
        if missing or not (cell.path / "summary.json").is_file():
            _run_cell(cell, missing, wanted, seed, workers, cluster, cluster_wall, origin)
        if tensorboard_dir:
            tensorboard.log_run_dir(cell.path, tensorboard_dir, cell.key, wanted)
        ev = evaluate_dir(cell.path, trials=trials, seed=seed, runs=wanted)
        finals = [float(results.smoothed(results.read_metrics(results.run_dir(cell.path, r) / "metrics.csv")["dx"])[-1])
                  for r in wanted]
        fm, fs = mean_se(finals)
        print(f"    final smoothed dx {fm:.2f} ± {fs:.2f}; non-gait {ev['stuck_mean']:.1f} ± {ev['stuck_se']:.1f} "
              f"of {trials} trials", flush=True)


def run_experiment(exp: Experiment, out: Path, *, runs: int, episodes: int | None, seed: int, trials: int,
                   workers: int | None, resume: bool = False, force: bool = False, cluster: str | None = None,
                   tensorboard_dir: Path | None = None) -> Path:
    """Run what is missing, evaluate every cell, write the report; return report.md's path.

    An out that holds an experiment is a UserError (nothing touched) unless resume or force."""
    from coordinator.analysis.report import write_report

    cells = experiment_cells(exp, out, episodes)
    claim_out(out, manifest(cells, seed, "an experiment",
                            {"experiment": exp.name, "source": shown_source(exp.source, EXPERIMENT_DIR)}),
              resume=resume, force=force)
    wanted = list(range(runs))
    start = time.perf_counter()
    run_cells(cells, runs=runs, seed=seed, trials=trials, workers=workers, cluster=cluster,
              origin={"experiment": exp.name}, tensorboard_dir=tensorboard_dir)
    wall = time.perf_counter() - start
    report = write_report(out, exp, {(c.scenario.scenario.name, c.condition.label): c.path for c in cells},
                          wanted, wall, seed=seed, trials=trials)
    stats = json.loads((out / "statistics.json").read_text())
    for name, s in stats.items():
        if "kruskal_speed" in s:
            print(f"{name}: speed of learning, Kruskal-Wallis {s['kruskal_speed']['text']}")
    print(f"{exp.name}: {len(cells)} condition(s) x {runs} run(s) in {wall:.1f} s; report: {report}")
    return report


def run_sweep(sweep: Sweep, out: Path, *, runs: int, episodes: int, seed: int, trials: int, workers: int | None,
              resume: bool = False, force: bool = False, cluster: str | None = None) -> Path:
    """Run what is missing of every cell, evaluate them, write sweep.json, the heat map and report.md; return
    report.md's path. An out that holds a sweep or an experiment is refused unless resume or force."""
    from coordinator.analysis.sweep import SWEEP_FILE, collect, write_sweep_report

    cells = sweep_cells(sweep, out, episodes)
    claim_out(out, manifest(cells, seed, "a sweep or experiment",
                            {"sweep": sweep.name, "source": shown_source(sweep.source, SWEEP_DIR)}),
              resume=resume, force=force)
    if force:
        (out / SWEEP_FILE).unlink(missing_ok=True)
    start = time.perf_counter()
    run_cells(cells, runs=runs, seed=seed, trials=trials, workers=workers, cluster=cluster,
              origin={"sweep": sweep.name})
    wanted = list(range(runs))
    found = [collect(c.path, c.scenario.scenario.name, c.condition.label.split("/")[0], c.condition.condition, wanted)
             for c in cells]
    columns = [(s.scenario.name, c) for s in sweep.scenarios for c in sweep.conditions]
    report = write_sweep_report(out, sweep.name, sweep.description, found, [s.label for s in sweep.settings], columns,
                                runs, episodes, time.perf_counter() - start)
    print(f"{sweep.name}: {len(cells)} cell(s) x {runs} run(s) x {episodes} episodes in "
          f"{time.perf_counter() - start:.1f} s; report: {report}")
    return report
