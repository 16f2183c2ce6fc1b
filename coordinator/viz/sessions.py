"""Recordings made in this process: a local engine's runs, a finished run from its files, test trials of policies.

Core objects: ``record_local_runs`` (``dgaps run --engine local --rerun``:
each run computed again with its actions recorded, which the engine does
exactly, and replayed into a recording), ``record_run_dir`` (a finished
run's recording from its ``actions.npy``, metrics and fault events),
``open_in_viewer`` (a recording file in a spawned viewer),
``record_trials`` (``dgaps render --rerun``: a test trial of each learned
policy, each under ``policies/run-<r>`` on one ``step`` timeline, side by
side) and ``RECORDING_NAME``.
"""

import subprocess
import sys
from pathlib import Path

from coordinator import results
from coordinator.viz.recording import Recording, Target, require_sdk
from coordinator.viz.replay import views_of_result, views_of_run
from scenarios.loader import Scenario


def _record(views, target: Target, name: str, scenario: Scenario) -> int:
    recording = Recording(target, name, scenario.robot.modules, ground=scenario.robot.ground)
    episodes = 0
    try:
        for view in views:
            recording.episode(view)
            episodes += 1
    finally:
        recording.close()
    return episodes


def record_local_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                      target: Target) -> list[Path | None]:
    """Each local run's recording (the engine run again, with its actions); the files written."""
    from coordinator.engine.local import run_local

    written = []
    for r in runs:
        result = run_local(scenario, condition, seed=seed, run=r, record_actions=True)
        run_target = target.for_run(results.run_dir(out, r))
        _record(views_of_result(scenario, seed, r, result), run_target, f"{out.name}-run-{r}", scenario)
        written.append(run_target.save)
    return written


def record_run_dir(scenario: Scenario, seed: int, run_dir: Path, target: Target) -> int:
    """A finished run's recording from its files; the episodes recorded."""
    return _record(views_of_run(scenario, seed, run_dir), target, f"{run_dir.parent.name}-{run_dir.name}", scenario)


def open_in_viewer(path: Path) -> subprocess.Popen:
    """Start a Rerun viewer on a recording file (the SDK's own viewer binary)."""
    require_sdk()
    return subprocess.Popen([sys.executable, "-m", "rerun", str(path)], start_new_session=True)


def record_trials(path: Path, runs: list[int], target: Target, *, steps: int | None = None, trial: int = 0,
                  seed: int | None = None) -> None:
    """A test trial of each run's learned policy, side by side on one step timeline."""
    from coordinator.analysis.evaluation import open_run_dir, play_trial

    rd = open_run_dir(path)
    rec = Recording(target, f"{Path(path).name}-trials", rd.scenario.robot.modules, ground=rd.scenario.robot.ground,
                    policies=tuple(f"run-{r}" for r in runs))
    try:
        for r in runs:
            times, frames = play_trial(rd.scenario, rd.theta(r), seed=rd.seed if seed is None else seed, run=r,
                                       trial=trial, steps=steps, every=1)
            rec.trial(f"run-{r}", times, frames)
    finally:
        rec.close()
