"""A slow, plain reference driver: Lattice + the learner + the streams, step by step.

It reads like docs/explanation/model.md, "The world" to "The learner", and is what the fast engine (and the
zenoh runtime) must reproduce exactly, for the conditions without exchanges.
``lost = (i, e, t)``: module i dies as step t of episode e begins; from then
on it is an inert block (it occupies its cell, decides nothing, learns
nothing), and dx stays the mean over every module.
"""

from typing import NamedTuple

import numpy as np

from coordinator.physics.lattice import Lattice, initial_cells
from protocol.streams import coordinator_stream, module_streams
from module_node.gaps import Schedule, policy_row, sample_row, update_row
from scenarios.loader import Scenario


class ReferenceRun(NamedTuple):
    """What the reference driver gives: per-episode dx, the actions (episodes x T x N, -1: none), final theta."""

    dx: np.ndarray
    actions: np.ndarray
    theta: np.ndarray


def reference_run(scenario: Scenario, condition: str, seed: int, run: int, episodes: int, lost=None):
    n, width, steps = scenario.robot.modules, scenario.robot.width, scenario.episode.steps
    lr = scenario.learning
    alpha_s = Schedule(lr.alpha_start, lr.alpha_end, lr.alpha_decay)
    beta_s = Schedule(lr.beta_start, lr.beta_end, lr.beta_decay)
    shared = condition == "central"
    theta = np.zeros((1 if shared else n, 256, 9))
    mods = module_streams(seed, run, n)
    coord = coordinator_stream(seed, run)
    sync = scenario.episode.schedule == "synchronous"
    probs = np.empty(9)
    scratch = np.empty(9)
    all_dx, all_actions = [], []
    for e in range(episodes):
        lat = Lattice(initial_cells(n, width), ground=scenario.robot.ground)
        start = lat.positions
        beta = beta_s(e)
        counts = np.zeros((n, 256, 9))
        actions = np.full((steps, n), -1, dtype=np.int64)

        def live(i):
            return lost is None or i != lost[0] or (e, t) < lost[1:]

        def decide(i):
            o = lat.observe(i)
            policy_row(theta[0 if shared else i, o], beta, probs)
            a = sample_row(probs, mods[i].random())
            counts[i, o, a] += 1
            actions[t, i] = a
            return a

        for t in range(steps):
            order = np.argsort(coord.random(n), kind="mergesort")
            if sync:
                chosen = [decide(i) if live(i) else None for i in range(n)]
                for i in order:
                    if live(i):
                        lat.apply(int(i), chosen[i])
            else:
                for i in order:
                    if live(int(i)):
                        lat.apply(int(i), decide(int(i)))
        rewards = (lat.positions - start)[:, 0].astype(float)
        dx = rewards.mean()
        alpha = alpha_s(e)
        if shared:
            total = counts.sum(axis=0)
            for o in np.flatnonzero(total.sum(axis=1)):
                update_row(theta[0, o], total[o], alpha * dx, beta, scratch)
        else:
            for i in range(n):
                r = rewards[i] if condition == "dgaps" else dx
                if r == 0.0 or (lost is not None and i == lost[0] and e >= lost[1]):
                    continue
                for o in np.flatnonzero(counts[i].sum(axis=1)):
                    update_row(theta[i, o], counts[i, o], alpha * r, beta, scratch)
        all_dx.append(dx)
        all_actions.append(actions)
    return ReferenceRun(np.array(all_dx), np.array(all_actions), theta[0] if shared else theta)


def replay(scenario, seed: int, actions: np.ndarray):
    """Positions (episodes x T+1 x N x 2) and dx from the recorded actions, with the coordinator's order keys."""
    e_count, steps, n = actions.shape
    rng = coordinator_stream(seed, 0)
    pos = np.zeros((e_count, steps + 1, n, 2), dtype=np.int64)
    dx = np.zeros(e_count)
    for e in range(e_count):
        lat = Lattice(initial_cells(n, scenario.robot.width), scenario.robot.ground)
        pos[e, 0] = lat.positions
        for t in range(steps):
            for i in np.argsort(rng.random(n), kind="mergesort"):
                if actions[e, t, i] >= 0:  # -1: no decision (lost)
                    lat.apply(int(i), int(actions[e, t, i]))
            pos[e, t + 1] = lat.positions
        dx[e] = (pos[e, -1, :, 0] - pos[e, 0, :, 0]).mean()
    return pos, dx
