"""A run directory on disk: per-run metrics and parameters, the combined table, the summary.

Core objects: ``METRIC_COLUMNS``, ``write_run`` (one run's files, written
atomically), ``finished_runs``, ``assemble`` (DIR/metrics.csv from the runs),
``write_summary`` / ``smoothed``, ``write_plan`` / ``read_plan`` (what DIR is
being filled with), ``run_entries`` / ``clear_run`` (what a run left in DIR,
and removing it).

Layout of DIR:
- ``run.json`` (``PLAN_FILE``): the condition, seed, engine and scenario
  settings, written before the first run, so that ``--resume`` can refuse a
  directory made with other settings;
- ``run-<r>/metrics.csv``: that run's rows; ``run-<r>/theta.npy``: its final
  parameters (256 x 9 for central, N x 256 x 9 otherwise);
- engine runs only, ``run-<r>/wire-bytes.npy`` (``WIRE_FILE``): episodes x 2
  int64, the bytes the exchange put on the wire in each episode as the
  engine counts them (``coordinator.engine.wire_bytes``), and the same with
  parameter shares carrying only their changed rows;
- zenoh runs only, ``run-<r>/wire/coordinator.json`` and
  ``run-<r>/wire/module-<i>.json`` (``protocol.wire_count``): what each
  process put on and took off the wire, rows of (direction, episode, kind,
  messages, payload_bytes, sealed_bytes), written as the process stops (the
  coordinator's header names the condition, seed and run); docs/explanation/runtime.md
  lists the runtime's other files;
- ``metrics.csv``: every run's rows, ordered by run then episode;
- ``summary.json``: scenario, condition, seed, versions, wall time, and the
  final 100-episode smoothed dx per run;
- ``learning-curve.png`` (``CURVE_FILE``), ``evaluation.json``
  (``EVALUATION_FILE``, from ``dgaps evaluate``) and the renders
  (``render-run-<r>.png`` / ``.gif``).
A file is written to a temporary name and renamed, so a crash never leaves a
torn file; ``run-<r>/metrics.csv`` existing means run r is complete.
"""

import csv
import io
import json
import os
import platform
import shutil
from importlib import metadata
from pathlib import Path

import numpy as np

from protocol.files import atomic_write_bytes, save_array

METRIC_COLUMNS = ("run", "episode", "alpha", "beta", "dx", "moves", "rounds")
WINDOW = 100
PLAN_FILE = "run.json"
WIRE_FILE = "wire-bytes.npy"
"""A run's exchange bytes per episode (engine runs; a zenoh run counts its own, ``wire/``)."""
CURVE_FILE = "learning-curve.png"
"""The run directory's plot: smoothed dx per episode, mean and s.e. over runs."""
EVALUATION_FILE = "evaluation.json"
RUN_ENTRIES = ("run-*", "metrics.csv", "summary.json", PLAN_FILE, EVALUATION_FILE, "*.png", "*.gif")
"""What dgaps writes at the top of a run directory (glob patterns): what --force clears."""


def run_dir(out: Path, run: int) -> Path:
    return out / f"run-{run}"


def metric_rows(run: int, result) -> list[list]:
    return [
        [run, e, repr(float(result.alpha[e])), repr(float(result.beta[e])), repr(float(result.dx[e])),
         int(result.moves[e]), int(result.rounds[e])]
        for e in range(len(result.dx))
    ]


def _csv_text(rows: list[list], header: bool) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header:
        w.writerow(METRIC_COLUMNS)
    w.writerows(rows)
    return buf.getvalue()


def write_run(out: Path, run: int, result) -> None:
    """Write run r's theta, then its metrics (the completion mark), atomically."""
    d = run_dir(out, run)
    d.mkdir(parents=True, exist_ok=True)
    save_array(d / "theta.npy", result.theta)
    if result.wire is not None:
        save_array(d / WIRE_FILE, np.stack([result.wire, result.delta], axis=1))
    atomic_write_bytes(d / "metrics.csv", _csv_text(metric_rows(run, result), header=True).encode())


def finished_runs(out: Path) -> set[int]:
    return {int(p.parent.name.split("-")[1]) for p in out.glob("run-*/metrics.csv")}


def assemble(out: Path, runs: list[int]) -> Path:
    """DIR/metrics.csv: the runs' tables, in run order, one header."""
    parts = []
    for i, r in enumerate(sorted(runs)):
        lines = (run_dir(out, r) / "metrics.csv").read_text().splitlines(keepends=True)
        parts.extend(lines if i == 0 else lines[1:])
    path = out / "metrics.csv"
    atomic_write_bytes(path, "".join(parts).encode())
    return path


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """A metrics.csv as columns of numbers."""
    table = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding=None)
    table = np.atleast_1d(table)
    return {name: np.asarray(table[name]) for name in table.dtype.names}


def smoothed(dx: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """Moving average over the last `window` episodes (shorter at the start)."""
    c = np.cumsum(np.insert(np.asarray(dx, dtype=np.float64), 0, 0.0))
    idx = np.arange(1, len(dx) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("dgaps", "numpy", "numba", "eclipse-zenoh", "msgpack", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def write_summary(out: Path, summary: dict) -> Path:
    path = out / "summary.json"
    atomic_write_bytes(path, (json.dumps(summary, indent=2) + "\n").encode())
    return path


def write_plan(out: Path, plan: dict) -> Path:
    path = out / PLAN_FILE
    atomic_write_bytes(path, (json.dumps(plan, indent=2) + "\n").encode())
    return path


def read_plan(out: Path) -> dict | None:
    """DIR/run.json, or None when there is none (or it is not JSON)."""
    try:
        return json.loads((out / PLAN_FILE).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def run_entries(out: Path) -> list[Path]:
    """The files and run folders that dgaps wrote at the top of DIR, sorted; [] for a fresh DIR."""
    if not out.is_dir():
        return []
    return sorted({p for pattern in RUN_ENTRIES for p in out.glob(pattern)
                   if not (p.is_dir() and not p.name.removeprefix("run-").isdigit())})


def clear_run(out: Path) -> None:
    """Remove what a run left in DIR (run_entries); anything else in DIR stays."""
    for p in run_entries(out):
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()

