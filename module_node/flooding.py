"""Collection of experience by id (Algorithm 3, flood-id), one module's side.

Core object: ``FloodingCore``. Interface: ``module_node.exchange``;
semantics: docs/explanation/agreement.md.

The module keeps one entry (R, C) per module id it has seen, its own first.
At ``RoundTick(r)`` it sends every entry that is new since the previous tick
(at r = 0: its own) to its face neighbours, one ``Flood`` per (entry,
neighbour), except back to the neighbour it came from, and reports
``RoundDone(r - 1, converged = no new id in round r - 1)``. A ``Flood``
whose origin it has seen is ignored (counted in ``repeats``); a new one is
stored and forwarded at the next tick. The clock ends the flood
(``END_ROUND``) when no module saw a new id for ``flood_timeout`` rounds, or
after ``max_rounds``. The module then learns from the mean of the collected
rewards and the sum of the collected counters (alpha unscaled): with no loss,
every module collects every id, which is ``central``'s update exactly.
Defences: with ``agreement.bounds`` a flood whose reward no episode allows
(|R| > T) is rejected, neither kept nor forwarded; with ``agreement.trim``
the module learns from the mean reward and the summed counters of what it
collected less the largest and the smallest reward (``trim_keep``, always).
"""

import math

import numpy as np

from module_node.agreement_math import trim_keep
from module_node.exchange import END_ROUND, ExchangeCore, Outbox, encode_counts
from protocol.messages import COORDINATOR_ID
from protocol import messages as m
from protocol.experience import TABLE_SHAPE
from protocol.errors import ProtocolError
from scenarios.loader import Agreement


class FloodingCore(ExchangeCore):
    """Flood (id, R, C) to the whole robot; learn from everything collected."""

    accepts = (m.Flood,)

    def __init__(self, module: int, agreement: Agreement, reward_bound: float = math.inf):
        super().__init__(module, agreement)
        self.reward_bound = reward_bound
        """Floods whose reward exceeds this in size are rejected (inf: no bounds)."""
        self.collected: dict[int, tuple[float, np.ndarray]] = {}
        """origin id -> (R, C) of every module seen this episode."""
        self.repeats = 0
        """Floods of an origin already seen this episode (the algorithm's normal redundancy)."""

    @classmethod
    def for_condition(cls, rule, module: int, agreement: Agreement, *, reward_bound: float = math.inf,
                      **_) -> "FloodingCore":
        return cls(module, agreement, reward_bound)

    def _begin(self, reward: float, counts: np.ndarray, now: float) -> Outbox:
        self.collected = {self.module: (reward, counts)}
        self.repeats = 0
        self._payload = {self.module: encode_counts(counts)}
        self._came_from: dict[int, int] = {}
        self._new = [self.module]
        self._saw_new = False
        self._round = -1
        return []

    def _tick(self, r: int, now: float) -> Outbox:
        if r == END_ROUND:
            self.done = True
            return []
        if r <= self._round:
            return self._reject("stale round tick")
        out: Outbox = []
        if self._round >= 0:
            out.append((COORDINATOR_ID, m.RoundDone(episode=self.episode, round=self._round, module=self.module,
                                                 converged=not self._saw_new, value=self._mean())))
            self.rounds += 1
        self._round = r
        self._saw_new = False
        self._take_cut(r)
        for origin in self._new:
            msg = m.Flood(episode=self.episode, sender=self.module, origin=origin,
                          reward=self.collected[origin][0], experience=self._payload[origin])
            out += [(j, msg) for j in self.neighbours if j != self._came_from.get(origin)]
        self._new = []
        return out

    def _receive(self, msg: m.Flood, now: float) -> Outbox:
        if msg.sender not in self.neighbours:
            return self._reject("not a neighbour")
        if msg.origin in self.collected:
            self.repeats += 1
            return []
        if abs(msg.reward) > self.reward_bound:
            return self._reject("implausible reward")
        try:
            counts = m.experience_of(msg)
        except ProtocolError:
            return self._reject("bad experience")
        self.collected[msg.origin] = (msg.reward, counts)
        self._payload[msg.origin] = msg.experience  # forwarded as received: bytes stay exact
        self._came_from[msg.origin] = msg.sender
        self._new.append(msg.origin)
        self._saw_new = True
        return []

    def _kept(self) -> list[int]:
        """The collected ids learned from, ascending (the engine's order): all, or all but the trimmed two."""
        ids = sorted(self.collected)
        if not self.agreement.trim:
            return ids
        keep = np.ones(len(ids), dtype=np.bool_)
        trim_keep(0.0, np.array([self.collected[i][0] for i in ids]), len(ids), keep, True)
        return [i for i, k in zip(ids, keep) if k]

    def _mean(self) -> float:
        ids = self._kept()
        return sum(self.collected[i][0] for i in ids) / len(ids)

    def _result(self) -> tuple[float, np.ndarray]:
        total = np.zeros(TABLE_SHAPE)
        for i in self._kept():
            total += self.collected[i][1]
        return self._mean(), total
