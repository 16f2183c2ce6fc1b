"""One module's GAPS learner as a module process holds it.

Core object: ``Learner`` — theta (256 x 9), the episode's decision uniforms
and its (observation, action) record, the counters, and the once-per-episode
update. It calls the compiled kernels of ``module_node.gaps`` exactly as the
fast engine does, so the same stream, observations and rewards give bitwise
the same actions and theta.

Random numbers: at the start of an episode of T steps the learner draws T
doubles from its stream (the engine's order: one per decision, in time
order), and step t's decision uses the t-th. Being asked again for the same
step (the coordinator re-asks when the observation changed before the
module's turn) uses the same uniform and replaces that step's record.

A decision's policy row pi(o, .) depends only on theta and beta, which
change between episodes: the learner keeps each row it computed until
theta or beta changes (``begin``, ``apply``, a new theta), so an
observation seen again in an episode costs a look-up, the same doubles.

Episode e's doubles are always the stream's doubles e*T .. e*T + T - 1, as in
the engine, which draws them for every module whether it takes part or not:
a module that missed episodes (dead, hung, restarted from a checkpoint)
skips the missed doubles with ``PCG64.advance`` (one double = one 64-bit
output) before it draws.
"""

import numpy as np

from module_node.gaps import policy_row, sample_row, update_row
from protocol.experience import N_ACTIONS, TABLE_SHAPE


_PLAIN = not hasattr(policy_row, "py_func")
"""The kernels run as plain Python (``protocol.jit.defer_compilation``): a decision reads theta's row as a list of
floats, the same doubles in the same operations."""


def warm_kernels() -> None:
    """Load the compiled kernels now (from numba's cache), not at the first decision."""
    theta, probs, scratch = np.zeros(N_ACTIONS), np.empty(N_ACTIONS), np.empty(N_ACTIONS)
    policy_row(theta, 1.0, probs)
    sample_row(probs, 0.5)
    update_row(theta, np.ones(N_ACTIONS), 0.0, 1.0, scratch)


class Learner:
    """theta, this episode's record and the GAPS update, for one module."""

    def __init__(self, rng: np.random.Generator, theta: np.ndarray | None = None):
        self.theta = np.zeros(TABLE_SHAPE) if theta is None else np.array(theta, dtype=np.float64)
        if self.theta.shape != TABLE_SHAPE:
            raise ValueError(f"theta must be {TABLE_SHAPE}, got {self.theta.shape}")
        self._rng = rng
        self._scratch = np.empty(N_ACTIONS)
        self.episode = -1
        self.alpha = 0.0
        self.beta = 0.0
        self._u = np.empty(0)
        self._drawn = 0
        self.observations = np.empty(0, dtype=np.int64)
        self.actions = np.empty(0, dtype=np.int64)

    @property
    def theta(self) -> np.ndarray:
        """The 256 x 9 preferences (changed in place only by ``apply``; set anew, the kept policy rows go)."""
        return self._theta

    @theta.setter
    def theta(self, value: np.ndarray) -> None:
        self._theta = value
        self._pi = {}  # observation -> pi(o, .) under this theta and beta

    def begin(self, episode: int, alpha: float, beta: float, steps: int) -> None:
        """Start an episode of `steps` steps with this alpha and beta (draws at position episode * steps)."""
        start = episode * steps
        if start < self._drawn:
            raise ValueError(f"episode {episode} starts at double {start} of the stream, already at {self._drawn}")
        if start > self._drawn:
            self._rng.bit_generator.advance(start - self._drawn)
        self.episode = episode
        self.alpha = float(alpha)
        self.beta = float(beta)
        self._pi = {}
        self._u = self._rng.random(steps)
        self._drawn = start + steps
        self.observations = np.full(steps, -1, dtype=np.int64)
        self.actions = np.full(steps, -1, dtype=np.int64)

    def decide(self, step: int, observation: int) -> int:
        """The action for this step's observation (and record it)."""
        if not 0 <= step < len(self._u):
            raise ValueError(f"step {step} outside 0..{len(self._u) - 1} of episode {self.episode}")
        probs = self._pi.get(observation)
        if probs is None:
            row = self._theta[observation]
            probs = self._pi[observation] = [0.0] * N_ACTIONS if _PLAIN else np.empty(N_ACTIONS)
            policy_row(row.tolist() if _PLAIN else row, self.beta, probs)
        a = int(sample_row(probs, float(self._u[step])))
        self.observations[step] = observation
        self.actions[step] = a
        return a

    def history(self) -> np.ndarray:
        """The episode's decided (o, a) rows in time order, T' x 2."""
        done = self.observations >= 0
        return np.stack([self.observations[done], self.actions[done]], axis=1)

    def counts(self) -> np.ndarray:
        """C[o, a] of this episode."""
        c = np.zeros(TABLE_SHAPE)
        done = self.observations >= 0
        np.add.at(c, (self.observations[done], self.actions[done]), 1.0)
        return c

    def update(self, reward: float, counts: np.ndarray | None = None) -> None:
        """theta += alpha * reward * (C - C_o pi), with this episode's own counters unless given."""
        self.apply(self.alpha, self.beta, reward, self.counts() if counts is None else counts)

    def apply(self, alpha: float, beta: float, reward: float, counts: np.ndarray) -> None:
        """The update of an episode with its alpha and beta (central: one this module missed, caught up)."""
        step = alpha * reward
        if step == 0.0:
            return
        self._pi = {}
        c = np.asarray(counts, dtype=np.float64)
        for o in np.flatnonzero(c.sum(axis=1)):
            update_row(self.theta[o], c[o], step, beta, self._scratch)
