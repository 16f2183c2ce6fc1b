"""``dgaps experiment``: a named experiment's learning runs, test trials and report.

Core objects: ``add_arguments``, ``plan`` (the (scenario, condition) cells of
an experiment with their run directories and resolved scenarios),
``check_manifest`` (refuses to resume into runs made with other settings),
``clear`` (``--force``), ``run_cells`` (the missing runs of cells, on a
process pool or a Dask cluster, then each cell's summary and test trials;
``dgaps sweep`` uses it too), ``run_experiment`` and ``main``.

Layout of DIR: ``<scenario>/<label>/`` is a normal run directory (``dgaps
run``'s files, plus evaluation.json); ``experiment.json`` records every
cell's condition, seed and settings; the report's files sit at the top (see
``coordinator.analysis.report``). A DIR that holds an experiment (its
``experiment.json``) is refused unless ``--resume`` (a run whose
run-<r>/metrics.csv exists is not run again) or ``--force`` (``clear``: the
old cells, report and figures are removed first).

The engine, the analysis (scipy, matplotlib) and numpy are imported inside
the functions that use them, so that ``dgaps experiment --help`` stays fast.
"""

import argparse
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator.cli.cluster import add_cluster_argument
from coordinator.cli.flags import writable_dir
from coordinator.cli.run import run_local_runs, summarize
from coordinator.errors import UserError
from scenarios.experiment import EXPERIMENT_DIR, Condition, Experiment, load_experiment, shipped_experiments
from scenarios.loader import Scenario, shown_source

MANIFEST = "experiment.json"
REPORT_ENTRIES = (MANIFEST, "report.md", "statistics.json", "*.png")
"""What an experiment writes at the top of DIR besides its cells (glob patterns): what --force clears."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME",
                   help=f"experiment: a shipped name ({', '.join(shipped_experiments())}) or a TOML file")
    p.add_argument("--runs", type=int, metavar="R", help="runs per condition (default: the experiment's)")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the experiment's)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: runs/<name>)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes (default: the number of cores)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed (default: the experiment's)")
    p.add_argument("--trials", type=int, metavar="K", help="test trials per learned policy (default: the experiment's)")
    p.add_argument("--tensorboard", type=Path, metavar="DIR",
                   help="also write TensorBoard event files, DIR/<scenario>/<label>/run-<r> (needs the tensorboard extra)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the experiment in --out: finished runs are kept, missing ones run")
    again.add_argument("--force", action="store_true",
                       help="replace the experiment in --out: its cells, report and figures are removed first")
    add_cluster_argument(p)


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


def plan(exp: Experiment, out: Path, episodes: int | None) -> list[Cell]:
    return [
        Cell(exp.scenario_for(s, c, episodes), c, out / s.scenario.name / c.label)
        for s in exp.scenarios
        for c in exp.conditions
    ]


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def check_manifest(out: Path, cells: list[Cell], seed: int) -> dict:
    """The manifest for these cells; UserError when DIR already holds a cell made differently."""
    # Through JSON, so that tuples compare equal to the lists read back.
    manifest = json.loads(json.dumps({c.key: {"condition": c.condition.condition, "seed": seed,
                                              "settings": c.scenario.to_dict()} for c in cells}))
    path = out / MANIFEST
    if path.is_file():
        try:
            old = json.loads(path.read_text())["cells"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise UserError(f"{path}: not a dgaps experiment manifest; use another --out") from None
        for key, new in manifest.items():
            if key not in old:
                continue
            was, now = _flat(old[key]), _flat(new)
            for k in sorted(set(was) | set(now)):
                if was.get(k) != now.get(k):
                    raise UserError(f"{out / key} holds runs made with {k} = {was.get(k)!r}, now {now.get(k)!r}; "
                                    f"use another --out or remove that folder")
        manifest = {**old, **manifest}
    return manifest


def clear(out: Path) -> None:
    """Remove the experiment in out: every cell its manifest names, the report, the figures, the manifest."""
    from coordinator import results

    try:
        keys = list(json.loads((out / MANIFEST).read_text())["cells"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError, TypeError):
        keys = []
    for key in keys:
        cell = out / key
        results.clear_run(cell)
        for d in (cell, cell.parent):  # the cell's folder and its scenario's, once empty
            if d.is_dir() and d != out and not any(d.iterdir()):
                d.rmdir()
    for pattern in REPORT_ENTRIES:
        for p in out.glob(pattern):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def claim_out(out: Path, cells: list[Cell], seed: int, *, resume: bool, force: bool, held: str, record: dict) -> None:
    """Make out this grid's (experiment or sweep): refused if it holds one unless resume (checked against its
    manifest) or force (its cells removed first); then its manifest, record plus the cells, written."""
    from protocol import files

    if (out / MANIFEST).exists() and not (resume or force):
        raise UserError(f"{out} already holds {held} ({MANIFEST}); add --resume to continue it, "
                        f"--force to replace it, or choose another --out")
    if force:
        clear(out)
    manifest = check_manifest(out, cells, seed)
    out.mkdir(parents=True, exist_ok=True)
    files.atomic_write_bytes(out / MANIFEST, (json.dumps({**record, "cells": manifest}, indent=2) + "\n").encode())


def check_grid_flags(args) -> None:
    """--runs, --episodes, --trials and --workers at least 1, --seed not negative (dgaps experiment and sweep)."""
    for flag in ("runs", "episodes", "trials", "workers"):
        v = getattr(args, flag)
        if v is not None and v < 1:
            raise UserError(f"--{flag} must be at least 1, got {v}")
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")


def run_cells(cells: list[Cell], *, runs: int, seed: int, trials: int, workers: int | None,
              cluster: str | None = None, origin: dict | None = None, tensorboard_dir: Path | None = None) -> None:
    """Run what is missing of runs 0..runs-1 in every cell, then summarize and evaluate each cell.

    cluster: a Dask scheduler address or 'local' (coordinator.cli.cluster), where
    every missing (cell, run) is one task; None: each cell's runs on a process
    pool. origin goes into every cell's summary.json (which experiment or sweep).
    """
    from coordinator import results
    from coordinator.analysis import tensorboard
    from coordinator.analysis.evaluation import evaluate_dir
    from coordinator.analysis.statistics import mean_se
    from coordinator.cli.cluster import RunTask, run_on_cluster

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
            t = time.perf_counter()
            cell.path.mkdir(parents=True, exist_ok=True)
            if missing and cluster is None:
                run_local_runs(cell.scenario, cell.condition.condition, seed, missing, cell.path, workers,
                               label=cell.key)
            results.assemble(cell.path, wanted)
            summarize(cell.path, cell.scenario, cell.condition.condition, seed, wanted,
                      time.perf_counter() - t + cluster_wall, "local",
                      {**(origin or {}), "label": cell.condition.label, "overrides": cell.condition.overrides,
                       "runs_this_time": missing, **({"cluster": cluster} if cluster is not None else {})})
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

    cells = plan(exp, out, episodes)
    claim_out(out, cells, seed, resume=resume, force=force, held="an experiment",
              record={"experiment": exp.name, "source": shown_source(exp.source, EXPERIMENT_DIR)})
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


def main(args) -> int:
    from coordinator.analysis import tensorboard

    exp = load_experiment(args.name)
    check_grid_flags(args)
    if args.tensorboard:
        tensorboard.require_writer()
    out = args.out or Path("runs") / exp.name
    writable_dir(out)
    run_experiment(
        exp,
        out,
        runs=args.runs or exp.runs,
        episodes=args.episodes,
        seed=exp.seed if args.seed is None else args.seed,
        trials=args.trials or exp.trials,
        workers=args.workers,
        tensorboard_dir=args.tensorboard,
        resume=args.resume,
        force=args.force,
        cluster=args.cluster,
    )
    return 0
