"""A finished run's episodes rebuilt from its recorded actions, for a recording made after the fact.

Core objects: ``replay_positions`` (every frame of every episode from the
actions: the coordinator's order stream and the lattice rules, as the run
played them), ``views_of_result`` (a local engine's ``RunResult``, recorded
with its actions, as ``protocol.telemetry.EpisodeView``s) and
``views_of_run`` (a run directory's run, from ``actions.npy``,
``metrics.csv`` and its fault events), and ``ReplayError``.

Each step draws the coordinator's N order keys
(``protocol.streams.coordinator_stream``) and applies every recorded
action (-1: the module took no decision, being lost) in key order, which is
what both engines do: the action recorded is the one applied, after any
re-ask. The states and events come through ``coordinator.viz.tap.Tap``,
the same reading of the fault events as a live run's.
"""

import json
from collections.abc import Iterator

import numpy as np

from coordinator import results
from coordinator.core.effects import Frame, Record, Row
from coordinator.core.zenoh_coordinator import ACTIONS_FILE, FAULTS_FILE
from coordinator.physics.lattice import Lattice, initial_cells
from coordinator.viz.tap import Tap
from protocol.streams import coordinator_stream
from protocol.telemetry import EpisodeView
from scenarios.loader import Scenario

class ReplayError(ValueError):
    """A run cannot be replayed: its actions are missing or do not fit its scenario."""


def replay_positions(scenario: Scenario, seed: int, run: int, actions: np.ndarray) -> Iterator[np.ndarray]:
    """Each episode's (T + 1) x N x 2 positions, in order, from the episodes x T x N actions."""
    n, steps = scenario.robot.modules, scenario.episode.steps
    if actions.ndim != 3 or actions.shape[1:] != (steps, n):
        raise ReplayError(f"actions of shape {actions.shape} do not fit {steps} steps of {n} modules")
    rng = coordinator_stream(seed, run)
    cells = initial_cells(n, scenario.robot.width)
    for episode in actions:
        lattice = Lattice(cells, scenario.robot.ground)
        frames = np.empty((steps + 1, n, 2), dtype=np.int64)
        frames[0] = lattice.positions
        for t in range(steps):
            for i in np.argsort(rng.random(n), kind="mergesort").tolist():
                if episode[t, i] >= 0:
                    lattice.apply(i, int(episode[t, i]))
            frames[t + 1] = lattice.positions
        yield frames


def _views(scenario: Scenario, positions: Iterator[np.ndarray], rows, events: list[dict]) -> Iterator[EpisodeView]:
    tap = Tap(scenario.robot.modules, scenario.episode.steps)
    by_episode: dict[int, list[dict]] = {}
    for ev in events:
        by_episode.setdefault(int(ev.get("episode", 0)), []).append(ev)
    for (e, alpha, beta, dx, moves, rounds), frames in zip(rows, positions):
        for ev in by_episode.get(e, []):
            tap.effect(Record(ev))
        for t, cells in enumerate(frames):
            tap.effect(Frame(e, t, cells, 0.0))
        yield tap.effect(Row(e, alpha, beta, dx, moves, rounds))


def views_of_result(scenario: Scenario, seed: int, run: int, result) -> Iterator[EpisodeView]:
    """The episodes of a local engine's RunResult (run with record_actions)."""
    if result.actions is None:
        raise ReplayError("the run was not recorded with its actions")
    rows = zip(range(len(result.dx)), map(float, result.alpha), map(float, result.beta), map(float, result.dx),
               map(int, result.moves), map(int, result.rounds))
    return _views(scenario, replay_positions(scenario, seed, run, result.actions), rows, [])


def views_of_run(scenario: Scenario, seed: int, run_dir) -> Iterator[EpisodeView]:
    """The episodes of the run in run_dir (run-<r>/): its actions.npy, metrics.csv and faults.json events."""
    path = run_dir / ACTIONS_FILE
    if not path.is_file():
        raise ReplayError(f"{run_dir}: no {ACTIONS_FILE} (record the run with --record-actions or --rerun-save)")
    run = int(run_dir.name.removeprefix("run-"))
    table = results.read_metrics(run_dir / "metrics.csv")
    rows = zip(map(int, table["episode"]), map(float, table["alpha"]), map(float, table["beta"]),
               map(float, table["dx"]), map(int, table["moves"]), map(int, table["rounds"]))
    faults = run_dir / FAULTS_FILE
    events = json.loads(faults.read_text()).get("events", []) if faults.is_file() else []
    return _views(scenario, replay_positions(scenario, seed, run, np.load(path)), rows, events)
