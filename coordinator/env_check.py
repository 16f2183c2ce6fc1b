"""The env held to the engine: GAPS learners played through the PettingZoo API.

Core objects: ``play_learners`` (one ``module_node.learner.Learner`` per agent,
on the module's own decision stream, driving a ``LatticeRobotEnv`` episode
after episode), ``EngineEquivalence`` (the figures) and
``engine_equivalence_test`` (a checker in the manner of PettingZoo's
``parallel_api_test``: it asserts, and returns what it measured).

The learners see only what the env gives an agent: its observation, its
reward, and under the sequential schedule ``infos[agent]["active_agent"]``
(whose turn it is). ``dgaps`` learns from the sum of a module's "own"
rewards, ``dgaps-mean`` from the sum of the "mean" rewards. Own rewards are
whole cells, so their sums are exact; a mean reward is a step's displacement
over N, so its sum over the episode is dx only to rounding: that is why theta
is compared within a tolerance and dx (from the env's positions) exactly.
"""

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from coordinator.checks import assert_same_run
from coordinator.engine.local import run_local
from coordinator.env import LatticeRobotEnv
from module_node.gaps import Schedule
from module_node.learner import Learner
from protocol.streams import module_stream
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario, replace

REWARD_OF = {c.name: c.reward for c in CONDITIONS.values() if c.exchange == "none"}
"""The conditions whose learning needs no exchange, and the env reward each learns from (the table's)."""
THETA_TOLERANCE = 1e-12


@dataclass(frozen=True, slots=True)
class EngineEquivalence:
    """What ``engine_equivalence_test`` compared."""

    episodes: int
    """Episodes played."""
    dx_env: np.ndarray
    """dx per episode from the env's positions."""
    dx_engine: np.ndarray
    """dx per episode of ``run_local``."""
    reward_dx_error: float
    """Largest |mean over agents of the summed rewards - engine dx| over the episodes."""
    theta_error: float
    """Largest |theta_env - theta_engine| over modules, rows and actions."""
    moved: float
    """Largest |theta| (that learning happened at all)."""


def play_learners(par_env: LatticeRobotEnv, condition: str, *, seed: int, episodes: int):
    """Play `episodes` learning episodes with one Learner per agent; (dx per episode, summed-reward dx, theta)."""
    if condition not in REWARD_OF:
        raise ValueError(f"condition {condition!r}: the env check covers {', '.join(REWARD_OF)}")
    base = par_env.unwrapped
    lr = base.scenario.learning
    alpha_s = Schedule(lr.alpha_start, lr.alpha_end, lr.alpha_decay)
    beta_s = Schedule(lr.beta_start, lr.beta_end, lr.beta_decay)
    agents = base.possible_agents
    index = {a: i for i, a in enumerate(agents)}
    learners = [Learner(module_stream(seed, base.run, i)) for i in range(len(agents))]
    sequential = base.schedule == "sequential"
    dx, reward_dx = np.empty(episodes), np.empty(episodes)
    for e in range(episodes):
        for learner in learners:
            learner.begin(e, alpha_s(e), beta_s(e), base.max_cycles)
        obs, infos = par_env.reset(seed=seed if e == 0 else None)
        start = base.positions[:, 0]
        summed = dict.fromkeys(agents, 0.0)
        while par_env.agents:
            t = base.cycle
            if sequential:
                active = infos[par_env.agents[0]]["active_agent"]
                actions = {active: learners[index[active]].decide(t, obs[active])}
            else:
                actions = {a: learners[index[a]].decide(t, obs[a]) for a in par_env.agents}
            obs, rewards, _, _, infos = par_env.step(actions)
            for a, r in rewards.items():
                summed[a] += r
        dx[e] = (base.positions[:, 0] - start).astype(np.float64).mean()
        returns = np.array([summed[a] for a in agents])
        reward_dx[e] = returns.mean()
        for learner, r in zip(learners, returns):
            learner.update(float(r))
    return dx, reward_dx, np.stack([learner.theta for learner in learners])


def engine_equivalence_test(scenario: Scenario, condition: str, *, schedule: str | None = None, seed: int = 0,
                            run: int = 0, episodes: int = 20) -> EngineEquivalence:
    """Assert that learners through the env compute the engine's run (``coordinator.checks.assert_same_run``: dx
    per episode exactly, theta within 1e-12) and that the summed rewards give dx."""
    if schedule is not None:
        scenario = replace(scenario, "episode", schedule=schedule)
    par_env = LatticeRobotEnv(scenario, reward=REWARD_OF.get(condition, "own"), run=run)
    dx, reward_dx, theta = play_learners(par_env, condition, seed=seed, episodes=episodes)
    ref = run_local(scenario, condition, seed=seed, run=run, episodes=episodes)
    figures = EngineEquivalence(
        episodes=episodes, dx_env=dx, dx_engine=ref.dx,
        reward_dx_error=float(np.abs(reward_dx - ref.dx).max()),
        theta_error=float(np.abs(theta - ref.theta).max()),
        moved=float(np.abs(ref.theta).max()))
    try:
        assert_same_run(SimpleNamespace(dx=dx, theta=theta), ref, theta_tol=THETA_TOLERANCE)
    except AssertionError as exc:
        raise AssertionError(f"{condition}, {scenario.episode.schedule}, the env against the engine: {exc}") from None
    assert figures.reward_dx_error <= THETA_TOLERANCE, (
        f"{condition}: the summed rewards give dx to {figures.reward_dx_error:.3g}")
    return figures
