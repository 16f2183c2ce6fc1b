"""Test trials of learned policies (docs/explanation/model.md, "Measurements"), and the thesis's stuck count.

Core objects: ``RunDirectory`` / ``open_run_dir`` (a run directory's scenario,
condition, seed and learned policies), ``play_trial`` (one test trial: the
engine's compiled ``play_episode`` with no learning, positions every k steps),
``PolicyEvaluation`` / ``evaluate_policy`` (the trials of one policy),
``evaluate_dir`` (every policy of a run directory, written to
DIR/evaluation.json) and ``format_table`` (the Table 5.1 style printout).

A trial starts from the initial configuration with the scenario's final beta
(``beta_end``) and lasts 2T steps under the scenario's schedule. It is
non-gait ("stuck") when the centre of mass moved less than ``STUCK_BELOW``
cells east over its second half (steps T..2T). Trial k of run r draws from
``protocol.streams.evaluation_streams(seed, r, k, N)``.
"""

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator import results
from protocol import files
from coordinator.analysis.errors import AnalysisError
from coordinator.engine.local import initial_state, play_episode
from coordinator.analysis.statistics import mean_se
from protocol.experience import TABLE_SHAPE
from protocol.streams import evaluation_streams
from scenarios.loader import SECTIONS, Scenario, ScenarioError, replace

STUCK_BELOW = 1.0
"""A trial is non-gait when its second-half centre-of-mass displacement is below this (cells)."""


# ---------------------------------------------------------------------------
# Reading a run directory


def scenario_from_settings(settings: dict, where: str) -> Scenario:
    """The Scenario that summary.json's "settings" describe, validated like a scenario file."""
    if not isinstance(settings, dict):
        raise ScenarioError(f"{where}: settings must be a table of sections")
    scenario = dataclasses.replace(Scenario(), source=where)
    for section, values in settings.items():
        if section not in SECTIONS:
            raise ScenarioError(f"{where}: unknown section {section!r} in settings (known: {', '.join(SECTIONS)})")
        if not isinstance(values, dict):
            raise ScenarioError(f"{where}: settings.{section} must be a table")
        scenario = replace(scenario, section, **values)
    return scenario


@dataclass(frozen=True, slots=True)
class RunDirectory:
    """A run directory's learning setup and the runs whose policies are on disk."""

    path: Path
    """The directory."""
    scenario: Scenario
    """The scenario the runs learned in (summary.json "settings")."""
    condition: str
    """The learning condition."""
    seed: int
    """The learning runs' root seed."""
    runs: tuple[int, ...]
    """Finished runs (metrics.csv and theta.npy present), ascending."""

    def theta(self, run: int) -> np.ndarray:
        """Run r's learned parameters: 256 x 9 (central) or N x 256 x 9."""
        return np.load(results.run_dir(self.path, run) / "theta.npy")


def open_run_dir(path: Path) -> RunDirectory:
    path = Path(path)
    summary_path = path / "summary.json"
    if not summary_path.is_file():
        raise AnalysisError(f"{path}: no summary.json, so not a run directory (write one with dgaps run or dgaps experiment)")
    try:
        summary = json.loads(summary_path.read_text())
        settings, condition, seed = summary["settings"], summary["condition"], summary["seed"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise AnalysisError(f"{summary_path}: not a dgaps summary ({type(exc).__name__}: {exc})") from None
    scenario = scenario_from_settings(settings, str(summary_path))
    runs = tuple(sorted(r for r in results.finished_runs(path) if (results.run_dir(path, r) / "theta.npy").is_file()))
    if not runs:
        raise AnalysisError(f"{path}: no finished run (run-<r>/metrics.csv with run-<r>/theta.npy)")
    return RunDirectory(path, scenario, str(condition), int(seed), runs)


# ---------------------------------------------------------------------------
# Trials


def policy_tables(theta: np.ndarray, modules: int) -> tuple[np.ndarray, bool]:
    """theta as play_episode's (tables x 256 x 9, shared) pair; a 256 x 9 theta is shared by all."""
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape == TABLE_SHAPE:
        return np.ascontiguousarray(theta[None]), True
    if theta.shape == (modules, *TABLE_SHAPE):
        return np.ascontiguousarray(theta), False
    raise AnalysisError(f"theta of shape {theta.shape} is neither {TABLE_SHAPE} (shared) nor {(modules, *TABLE_SHAPE)} (one per module)")


def play_trial(scenario: Scenario, theta: np.ndarray, *, seed: int, run: int, trial: int,
               steps: int | None = None, every: int | None = None, beta: float | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """One test trial of a policy: (times, positions) with positions (frames x N x 2) in lattice cells.

    Frames are at steps 0, every, 2 every, ... and the last step; steps
    defaults to 2T, every to T, beta to the scenario's beta_end. Splitting
    into frames does not change the trial: each stretch consumes its slice of
    the same draws.
    """
    n, width = scenario.robot.modules, scenario.robot.width
    steps = 2 * scenario.episode.steps if steps is None else steps
    every = scenario.episode.steps if every is None else every
    if steps < 1 or every < 1:
        raise ValueError(f"steps ({steps}) and every ({every}) must be at least 1")
    beta = scenario.learning.beta_end if beta is None else beta
    tables, shared = policy_tables(theta, n)
    grid, pos = initial_state(n, width, steps, scenario.robot.ground)
    origin = pos[0].copy()  # module 0 starts at lattice (0, 0)
    mod_rngs, coord_rng = evaluation_streams(seed, run, trial, n)
    u_dec = np.stack([r.random(steps) for r in mod_rngs])
    u_perm = coord_rng.random(steps * n).reshape(steps, n)
    synchronous = scenario.episode.schedule == "synchronous"
    live = np.ones(n, dtype=np.bool_)
    times = sorted({*range(0, steps, every), steps})
    frames = [pos - origin]
    for a, b in zip(times[:-1], times[1:]):
        hist_o = np.zeros((n, b - a), dtype=np.int64)
        hist_a = np.zeros((n, b - a), dtype=np.int64)
        play_episode(grid, pos, tables, shared, beta, synchronous, np.ascontiguousarray(u_dec[:, a:b]),
                     u_perm[a:b], hist_o, hist_a, live)
        frames.append(pos - origin)
    return np.array(times), np.stack(frames)


@dataclass(frozen=True, slots=True)
class PolicyEvaluation:
    """The test trials of one learned policy."""

    run: int
    """The learning run the policy came from."""
    dx_second_half: tuple[float, ...]
    """Centre-of-mass displacement over steps T..2T, per trial."""
    dx: tuple[float, ...]
    """Centre-of-mass displacement over all 2T steps, per trial."""

    @property
    def stuck(self) -> int:
        """Non-gait trials: second-half displacement below STUCK_BELOW."""
        return sum(d < STUCK_BELOW for d in self.dx_second_half)


def evaluate_policy(scenario: Scenario, theta: np.ndarray, *, seed: int, run: int, trials: int,
                    progress: Callable[[int], None] | None = None) -> PolicyEvaluation:
    """The trials of one policy; progress(1) after each."""
    half, total = [], []
    for k in range(trials):
        _, frames = play_trial(scenario, theta, seed=seed, run=run, trial=k)
        x = frames[:, :, 0].mean(axis=1)
        half.append(float(x[2] - x[1]))
        total.append(float(x[2] - x[0]))
        if progress is not None:
            progress(1)
    return PolicyEvaluation(run, tuple(half), tuple(total))


def evaluate_dir(path: Path, trials: int = 10, seed: int | None = None, runs: list[int] | None = None,
                 progress: Callable[[int], None] | None = None) -> dict:
    """Evaluate every finished run's policy (or the given runs); write and return DIR/evaluation.json.

    progress(1) after every trial."""
    if trials < 1:
        raise AnalysisError(f"trials must be at least 1, got {trials}")
    rd = open_run_dir(path)
    chosen = list(rd.runs) if runs is None else sorted(runs)
    missing = sorted(set(chosen) - set(rd.runs))
    if missing:
        raise AnalysisError(f"{path}: run {missing[0]} has no learned policy (run-{missing[0]}/theta.npy)")
    seed = rd.seed if seed is None else seed
    if seed < 0:
        raise AnalysisError(f"the trials' seed must be non-negative, got {seed}")
    evals = [evaluate_policy(rd.scenario, rd.theta(r), seed=seed, run=r, trials=trials, progress=progress)
             for r in chosen]
    stuck_mean, stuck_se = mean_se([e.stuck for e in evals])
    half_mean, half_se = mean_se([np.mean(e.dx_second_half) for e in evals])
    out = {
        "scenario": rd.scenario.scenario.name,
        "condition": rd.condition,
        "seed": seed,
        "trials": trials,
        "steps": 2 * rd.scenario.episode.steps,
        "beta": rd.scenario.learning.beta_end,
        "schedule": rd.scenario.episode.schedule,
        "stuck_below": STUCK_BELOW,
        "policies": [
            {"run": e.run, "stuck": e.stuck, "dx_second_half": list(e.dx_second_half), "dx": list(e.dx)}
            for e in evals
        ],
        "stuck_mean": stuck_mean,
        "stuck_se": stuck_se,
        "dx_second_half_mean": half_mean,
        "dx_second_half_se": half_se,
    }
    files.atomic_write_bytes(Path(path) / results.EVALUATION_FILE, (json.dumps(out, indent=2) + "\n").encode())
    return out


def format_table(ev: dict) -> str:
    """The evaluation as lines: one per policy, then mean +- s.e. over policies."""
    t, steps = ev["trials"], ev["steps"]
    lines = [
        f"{ev['scenario']} {ev['condition']}: {t} test trial(s) of {steps} steps per policy, beta = {ev['beta']:g}, "
        f"{ev['schedule']}; non-gait when dx over steps {steps // 2}..{steps} < {ev['stuck_below']:g}",
        f"{'run':>4} {'non-gait':>9} {'dx 2nd half':>12} {'dx all':>8}",
    ]
    for p in ev["policies"]:
        lines.append(f"{p['run']:>4} {p['stuck']:>6}/{t:<2} {np.mean(p['dx_second_half']):>12.2f} {np.mean(p['dx']):>8.2f}")
    lines.append(f"mean ± s.e. over {len(ev['policies'])} policies: non-gait {ev['stuck_mean']:.1f} ± {ev['stuck_se']:.1f} "
                 f"of {t}; dx over the 2nd half {ev['dx_second_half_mean']:.2f} ± {ev['dx_second_half_se']:.2f}")
    return "\n".join(lines)
