"""A lying module (fault kind ``lie``): what it shares instead of its own reward and counters, in a process and in the engine.

Core objects: ``CODES`` (what -> the engine's code), ``lied_reward`` and
``random_history`` (compiled, called by a module process and by the fast
engine alike), ``Lie`` (one module's lie over its episodes:
``apply(episode, reward, history)``) and ``lie_of`` (a scenario's faults ->
one module's ``Lie``, or None).

A liar lies from the episode of its event on, for ``duration`` episodes (0:
to the end of the run); its module and episode are given, never drawn, so
that the module reads its lie from the scenario alone. What it shares (``scenarios.conditions.LIES``):

- ``inflate``: R + 2T, a reward no episode allows (a module moves at most
  one cell a step, so |R| <= T);
- ``flip``: -R;
- ``counters``: its own reward, and the counters of T random (observation,
  action) rows, uniform over the table (``protocol.streams.lie_stream``,
  T doubles per episode from episode 0 on): plausible counts, meaningless
  ones;
- ``stale``: the reward and counters of the episode its lie began, in every
  episode after it.

It believes what it shares (it learns from it too, as a module with a
broken sensor does). In agree-end and agree-rc it keeps sharing it in every
round instead of averaging (its value is pinned, ``ExchangeCore.pinned``): a
liar that averaged would dilute its own lie in a few rounds. flood-id,
gossip and central take its values once.
"""

import numpy as np

from protocol.experience_kernels import CELLS, N_ACTIONS
from protocol.jit import njit
from protocol.streams import lie_stream
from scenarios.conditions import LIES
from scenarios.loader import Faults

CODES = {what: k for k, what in enumerate(LIES)}
"""The engine's code of each lie."""
INFLATE, FLIP, COUNTERS, STALE = (CODES[w] for w in ("inflate", "flip", "counters", "stale"))
INFLATE_STEPS = 2.0
"""inflate adds this many times T to the reward."""


@njit(plain=True)
def lied_reward(code, reward, stale_reward, steps):
    """The reward a liar of this code shares, its own being reward (stale_reward: the one its lie began with)."""
    if code == INFLATE:
        return reward + INFLATE_STEPS * steps
    if code == FLIP:
        return -reward
    if code == STALE:
        return stale_reward
    return reward


@njit(plain=True)
def random_history(u, obs, act):
    """obs[t], act[t] = the table cell floor(u[t] * 256 * 9) as (observation, action), for every t."""
    for t in range(u.shape[0]):
        cell = int(u[t] * CELLS)
        obs[t] = cell // N_ACTIONS
        act[t] = cell % N_ACTIONS


class Lie:
    """What one module shares over a run: its own values outside [first, until), the lie inside."""

    def __init__(self, what: str, first: int, until: int | None, seed: int, run: int, steps: int):
        if what not in CODES:
            raise ValueError(f"a lie is one of {', '.join(LIES)}, got {what!r}")
        self.code, self.first, self.until, self.steps = CODES[what], first, until, steps
        self._rng = lie_stream(seed, run)
        self._drawn = 0
        self._stale: tuple[float, np.ndarray] | None = None

    def active(self, episode: int) -> bool:
        return self.first <= episode and (self.until is None or episode < self.until)

    def apply(self, episode: int, reward: float, history: np.ndarray) -> tuple[float, np.ndarray]:
        """(reward, T x 2 history) to share in episode (its own, unless it lies then)."""
        if not self.active(episode):
            return reward, history
        if self._stale is None or episode == self.first:
            self._stale = (float(reward), np.array(history, copy=True))
        shared = float(lied_reward(self.code, float(reward), self._stale[0], float(self.steps)))
        if self.code == STALE:
            return shared, self._stale[1].copy()
        if self.code == COUNTERS:
            return shared, self._random(episode)
        return shared, history

    def _random(self, episode: int) -> np.ndarray:
        start = episode * self.steps  # the engine draws T doubles for every episode from 0 on
        self._rng.bit_generator.advance(start - self._drawn)
        u = self._rng.random(self.steps)
        self._drawn = start + self.steps
        out = np.empty((self.steps, 2), dtype=np.int64)
        obs, act = np.empty(self.steps, dtype=np.int64), np.empty(self.steps, dtype=np.int64)
        random_history(u, obs, act)
        out[:, 0], out[:, 1] = obs, act
        return out


def lie_event(faults: Faults):
    """The scenario's one lie event, or None (the loader allows at most one)."""
    return next((e for e in faults.events if e.kind == "lie"), None)


def lie_of(faults: Faults, module: int, seed: int, run: int, steps: int) -> Lie | None:
    """The lie of `module` in the scenario's faults, or None."""
    e = lie_event(faults)
    if e is None or e.module != module:
        return None
    return Lie(e.what, e.episode, e.episode + e.duration if e.duration else None, seed, run, steps)
