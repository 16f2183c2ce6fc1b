"""The fast engine's agreement math equals the message-level cores over the in-memory bus.

A plain driver plays each episode on a ``Lattice`` with per-module learners
and the run's streams (as ``tests/reference.py`` does), runs the condition's
exchange through the cores and the clock on ``coordinator.simulation.memory_bus.Bus`` (messages
encoded and decoded, delivery interleaved from a seed), and learns from the
cores' results. Same seed, same scenario: the actions must be the engine's
recorded ones, and the agreed rewards, the rounds, the agreed counters and
the final theta must match. The bus passes message objects here (the cores
still code the counters as rle bytes); tests/test_agreement.py runs the
cores over the full wire form.
"""

import numpy as np
import pytest

from coordinator.engine import exchange_math as xm
from coordinator.checks import assert_same_run
from coordinator.engine.local import RunResult, condition_params, grid_origin, initial_state, run_local
from coordinator.core.exchange_clock import clock_for
from coordinator.physics.lattice import Lattice, initial_cells
from protocol.streams import coordinator_stream, gossip_stream, module_streams
from module_node.cores import make_core
from protocol.messages import COORDINATOR_ID
from module_node.gaps import Schedule, policy_row, sample_row, update_row
from scenarios.conditions import CONDITIONS
from coordinator.simulation.memory_bus import BUS_TIMING, Bus, exchange, faces

EPISODES = 50


def engine_view(lat: Lattice, width: int, steps: int):
    """The lattice's configuration as the engine's grid, positions and origin."""
    n = lat.n
    grid, _ = initial_state(n, width, steps)  # a grid of the engine's size, emptied below
    grid[grid > 0] = 0
    origin = grid_origin(steps)
    pos = lat.positions + origin
    grid[pos[:, 0], pos[:, 1]] = np.arange(1, n + 1, dtype=np.int32)
    return grid, pos, origin


def drive(s, condition, seed, run):
    """Play EPISODES through Lattice + cores + clock; per-episode records and the thetas."""
    n, width, steps = s.robot.modules, s.robot.width, s.episode.steps
    ag = s.agreement
    alpha_s = Schedule(s.learning.alpha_start, s.learning.alpha_end, s.learning.alpha_decay)
    beta_s = Schedule(s.learning.beta_start, s.learning.beta_end, s.learning.beta_decay)
    theta = np.zeros((n, 256, 9))
    mods = module_streams(seed, run, n)
    coord = coordinator_stream(seed, run)
    cores = {i: make_core(condition, i, ag, gossip_rng=gossip_stream(seed, run, i), gossip_interval=1.0)
             for i in range(n)}
    clock = clock_for(condition, ag, BUS_TIMING)
    bus = Bus(seed=seed + 17, clock_first=condition == "flood-id", wire=False)
    params = condition_params(s)
    probs, scratch = np.empty(9), np.empty(9)
    out = {"actions": [], "agreed": [], "rounds": [], "counts_err": []}
    for e in range(EPISODES):
        lat = Lattice(initial_cells(n, width))
        start = lat.positions
        beta = beta_s(e)
        counts = np.zeros((n, 256, 9))
        actions = np.zeros((steps, n), dtype=np.int64)
        rounds = 0
        for t in range(steps):
            before = lat.positions[:, 0]
            for i in np.argsort(coord.random(n), kind="mergesort"):
                i = int(i)
                o = lat.observe(i)
                policy_row(theta[i, o], beta, probs)
                a = sample_row(probs, mods[i].random())
                counts[i, o, a] += 1
                actions[t, i] = a
                lat.apply(i, a)
            if condition == "agree-step":
                f, pos, moved = faces(lat), lat.positions, lat.positions[:, 0] - before
                for i in range(n):
                    bus.send(i, cores[i].step(e, t, float(moved[i]), f[i], pos[i], bus.now))
                bus.send(COORDINATOR_ID, clock.start(e, range(n), bus.now, first_round=t * ag.step_exchanges))
                bus.run(cores, clock)
                rounds += clock.rounds
        rewards = (lat.positions - start)[:, 0].astype(float)
        results = exchange(bus, cores, None if condition == "agree-step" else clock, e, lat, rewards, counts)
        if condition != "agree-step":
            rounds = clock.rounds
        agreed = np.array([results[i][0] for i in range(n)])
        mixed = np.array([results[i][1] for i in range(n)])
        # The engine's mixing matrix at this configuration, from the same uniforms.
        grid, pos, origin = engine_view(lat, width, steps)
        u = np.zeros((n, 2, 0))
        if condition == "gossip":
            u = np.stack([gossip_stream(seed, run, i).random(2 * ag.gossip_rounds * (e + 1))
                          .reshape(e + 1, 2, ag.gossip_rounds)[e] for i in range(n)])
        e_agreed, mix = np.empty(n), np.eye(n)
        own, _ = xm.end_of_episode(CONDITIONS[condition].code, grid, pos, origin, rewards,
                                      rewards.mean(), agreed[:, None].copy(), np.ones(n, dtype=np.bool_),
                                      params, u, e_agreed, mix)
        expect = counts if own else np.einsum("ij,jab->iab", mix, counts)
        out["counts_err"].append(np.abs(mixed - expect).max())
        alpha = alpha_s(e) * (s.learning.alpha_scale if CONDITIONS[condition].scaled else 1.0)
        for i in range(n):
            for o in np.flatnonzero(mixed[i].sum(axis=1)):
                update_row(theta[i, o], mixed[i, o], alpha * agreed[i], beta, scratch)
        out["actions"].append(actions)
        out["agreed"].append(agreed)
        out["rounds"].append(rounds)
    rejected = sum(sum(c.rejected.values()) for c in cores.values())
    return {k: np.array(v) for k, v in out.items()}, theta, rejected


CASES = [
    ("agree-step", "neighbors"), ("agree-step", "pairwise"),
    ("agree-end", "neighbors"), ("agree-end", "pairwise"),
    ("agree-rc", "neighbors"), ("agree-rc", "pairwise"),
    ("flood-id", "neighbors"), ("gossip", "neighbors"),
]


@pytest.mark.parametrize("condition,update", CASES)
def test_engine_equals_cores(condition, update, small):
    s = small(steps=8, width=2, fast_learning=True, max_rounds=300,
              settings=[f"agreement.update={update}", "agreement.tolerance=1e-3", "agreement.gossip_rounds=12"])
    res = run_local(s, condition, seed=11, run=2, episodes=EPISODES, record_actions=True)
    got, theta, rejected = drive(s, condition, seed=11, run=2)
    cores = RunResult(dx=None, alpha=None, beta=None, moves=None, rounds=got["rounds"], theta=theta,
                      actions=got["actions"], agreed=got["agreed"])
    assert_same_run(cores, res, theta_tol=1e-9, agreed_tol=1e-9)  # actions, rounds; theta, agreed rewards
    assert got["counts_err"].max() < 1e-9
    assert np.abs(res.theta).max() > 0.1  # it learned: the comparison is not of zeros
    assert rejected == 0  # no loss, no duplicates: every message was welcome
