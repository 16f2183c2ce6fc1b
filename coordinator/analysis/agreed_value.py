"""What neighbour averaging agrees on at an episode's end, against the robot's mean reward (the thesis's figure 5-4a).

Core objects: ``grid_of`` (an engine grid holding a configuration),
``EpisodeAgreement`` / ``episode_agreement`` (one episode of a learned
policy: the modules' own rewards, their mean, the value neighbour averaging
converges to, and the (1 + degree)-weighted mean that theory predicts) and
``agreement_of_dir`` (many episodes of every policy of a run directory),
``agreement_during_learning`` (the episodes of agree-end learning runs, as
they learn), ``agreement_summary`` (the distribution over episodes) and
``agreed_study`` (the summaries of several sources, written to agreed.json:
the whole of ``dgaps agreed``).

An episode here is a test trial of T steps (``play_trial``, its own seeded
streams, final beta, no learning) of a learned policy, so the configurations
are those the policy really reaches. At its end every module's reward is its
own eastward displacement; the exchange is the engine's own compiled
``coordinator.engine.exchange_math.average`` with the scenario's tolerance
and round limit, as agree-end and agree-rc run it. The thesis's example
configuration gave R_agree = 0.63 against R_mean = 2.4.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator.analysis.evaluation import open_run_dir, play_trial
from coordinator.engine import exchange_math as xm
from coordinator.engine.local import grid_origin, initial_state
from scenarios.conditions import ConditionName as C


def grid_of(cells: np.ndarray, scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid, positions in grid cells, origin) of a configuration given in lattice cells (N x 2)."""
    n, width = scenario.robot.modules, scenario.robot.width
    # A grid with the margins of a 2T-step trial holds any configuration a trial reaches.
    grid, start = initial_state(n, width, 2 * scenario.episode.steps, scenario.robot.ground)
    origin = grid_origin(2 * scenario.episode.steps, scenario.robot.ground)
    grid[start[:, 0], start[:, 1]] = 0
    pos = np.ascontiguousarray(cells + origin, dtype=np.int64)
    grid[pos[:, 0], pos[:, 1]] = np.arange(1, n + 1, dtype=np.int32)
    return grid, pos, origin


@dataclass(frozen=True, slots=True)
class EpisodeAgreement:
    """One episode's rewards and what averaging makes of them."""

    mean: float
    """The robot's reward dx: the plain mean of the modules' rewards."""
    agreed: float
    """The mean over modules of their values after neighbour averaging (they agree to the tolerance)."""
    spread: float
    """Largest minus smallest module value after averaging (how far from one agreed value)."""
    weighted: float
    """The (1 + degree)-weighted mean of the rewards, the limit of neighbour averaging (nan: not known)."""
    rounds: int
    """Averaging rounds used."""


def episode_agreement(scenario, start: np.ndarray, end: np.ndarray) -> EpisodeAgreement:
    """Rewards from start to end (N x 2 lattice cells) and their neighbour average at end."""
    rewards = (end[:, 0] - start[:, 0]).astype(np.float64)
    grid, pos, origin = grid_of(end, scenario)
    n = len(rewards)
    live = np.ones(n, dtype=np.bool_)
    faces = np.empty((n, 4), dtype=np.int64)
    xm.live_faces(grid, pos, live, faces)
    degree = (faces >= 0).sum(axis=1)
    x = rewards.copy()
    a = scenario.agreement
    rounds = xm.average(grid, pos, origin, live, False, a.tolerance, a.max_rounds, x, False, np.zeros((n, n)))
    weights = 1.0 + degree
    return EpisodeAgreement(float(rewards.mean()), float(x.mean()), float(x.max() - x.min()),
                            float((weights * rewards).sum() / weights.sum()), int(rounds))


def agreement_of_dir(path: Path, episodes: int = 100, runs: list[int] | None = None) -> list[EpisodeAgreement]:
    """`episodes` T-step test episodes of every finished run's policy (trial k's streams for episode k)."""
    rd = open_run_dir(path)
    chosen = list(rd.runs) if runs is None else sorted(runs)
    steps = rd.scenario.episode.steps
    out = []
    for r in chosen:
        theta = rd.theta(r)
        for k in range(episodes):
            _, frames = play_trial(rd.scenario, theta, seed=rd.seed, run=r, trial=k, steps=steps, every=steps)
            out.append(episode_agreement(rd.scenario, frames[0], frames[-1]))
    return out


def agreement_during_learning(scenario, *, seed: int, runs: list[int], episodes: int) -> list[EpisodeAgreement]:
    """Every episode of agree-end learning runs: dx against the value each module learned from.

    The engine records the reward every module used (run_local's ``agreed``);
    the configuration is not kept, so ``weighted`` is nan and ``rounds`` the
    run's count for that episode.
    """
    from coordinator.engine.local import run_local
    from scenarios.loader import replace

    s = replace(scenario, "episode", episodes=episodes)
    out = []
    for r in runs:
        res = run_local(s, C.AGREE_END, seed=seed, run=r, record_actions=True)
        for e in range(episodes):
            a = res.agreed[e]
            out.append(EpisodeAgreement(float(res.dx[e]), float(a.mean()), float(a.max() - a.min()), float("nan"),
                                        int(res.rounds[e])))
    return out


def _quartiles(v: np.ndarray) -> list[float] | None:
    return [float(x) for x in np.percentile(v, [25, 50, 75])] if len(v) else None


def agreement_summary(episodes: list[EpisodeAgreement]) -> dict:
    """The distribution over episodes: quartiles of agreed / mean and of agreed - mean, and how well theory predicts."""
    mean = np.array([e.mean for e in episodes])
    agreed = np.array([e.agreed for e in episodes])
    weighted = np.array([e.weighted for e in episodes])
    moved = np.abs(mean) > 1e-12
    ratio = agreed[moved] / mean[moved]
    return {
        "episodes": len(episodes),
        "mean_reward": _quartiles(mean),
        "agreed": _quartiles(agreed),
        "ratio_agreed_to_mean": _quartiles(ratio),
        "difference_agreed_minus_mean": _quartiles(agreed - mean),
        "share_agreed_below_mean": float(np.mean(agreed < mean - 1e-9)),
        "share_ratio_below_half": float(np.mean(ratio < 0.5)) if len(ratio) else None,
        "max_error_of_weighted_mean": (float(np.max(np.abs(agreed - weighted)))
                                       if np.all(np.isfinite(weighted)) else None),
        "max_spread": float(max(e.spread for e in episodes)),
        "rounds_median": float(np.median([e.rounds for e in episodes])),
    }


def agreed_study(dirs: list[Path], episodes: int, out: Path, learn: str | None = None, seed: int = 0,
                 runs: int = 0) -> dict:
    """name -> agreement_summary of every run directory (episodes test episodes per policy) and, with learn (a
    scenario's file or shipped name), of `runs` agree-end learning runs of `episodes` episodes; written to
    out/agreed.json."""
    from protocol import files
    from scenarios.loader import load

    found = {str(d): agreement_of_dir(d, episodes=episodes) for d in dirs}
    if learn is not None:
        found[f"learning {learn}"] = agreement_during_learning(
            load(learn), seed=seed, runs=list(range(runs)), episodes=episodes)
    summaries = {name: agreement_summary(found_episodes) for name, found_episodes in found.items()}
    out.mkdir(parents=True, exist_ok=True)
    files.atomic_write_bytes(out / "agreed.json", (json.dumps(summaries, indent=2) + "\n").encode())
    return summaries
