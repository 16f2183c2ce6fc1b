"""Asynchronous push-sum gossip (Algorithm 4, gossip), one module's side.

Core object: ``GossipCore``. Interface: ``module_node.exchange``;
semantics: docs/explanation/agreement.md.

The module holds sums (s_R, s_C, w), starting at (R, C, 1). At the start of
an exchange it draws, from its own gossip stream, G = gossip_rounds delays
and then G partner choices (uniforms in [0, 1)); activation k happens at
``now + interval * (d_0 + ... + d_k)``. An activation keeps half of the sums
and pushes the other half (``Gossip``) to the live face neighbour
``neighbours[int(u_k * degree)]`` (N, E, S, W order; none: it keeps all). A
received push is added to the sums. Mass is conserved, so s / w tends to the
exact mean whatever the order. After its last activation the module reports
``RoundDone(round=G, converged=True)``; the clock ends the exchange with the
end tick once every module has reported and pushes in flight have landed,
and the module learns from s_R / w and s_C / w, alpha * alpha_scale.
"""

import numpy as np

from module_node.exchange import END_ROUND, ExchangeCore, Outbox, encode_counts
from protocol.messages import COORDINATOR_ID
from protocol import messages as m
from protocol.errors import MisuseError, ProtocolError
from scenarios.conditions import Condition
from scenarios.loader import Agreement


class GossipCore(ExchangeCore):
    """Push-sum of (R, C) with random neighbours at random times."""

    accepts = (m.Gossip,)

    def __init__(self, module: int, agreement: Agreement, rng: np.random.Generator, *, interval: float):
        super().__init__(module, agreement)
        if not interval > 0:
            raise MisuseError(f"gossip interval must be positive, got {interval!r}")
        self.rng = rng
        self.interval = float(interval)
        self._times = np.empty(0)
        self._next = 0
        self._s, self._w = 0.0, 1.0

    @classmethod
    def for_condition(cls, rule: Condition, module: int, agreement: Agreement, *,
                      gossip_rng: np.random.Generator | None, gossip_interval: float, **_) -> "GossipCore":
        if gossip_rng is None:
            raise MisuseError("gossip needs the module's gossip stream (gossip_rng)")
        return cls(module, agreement, gossip_rng, interval=gossip_interval)

    @property
    def estimate(self) -> float:
        """The current reward estimate s_R / w."""
        return self._s / self._w

    @property
    def mass(self) -> tuple[float, float]:
        """The push-sum reward sum and weight (s_R, w) this module holds."""
        return self._s, self._w

    @property
    def wakeup(self) -> float | None:
        if self.done or self._next >= len(self._times):
            return None
        return float(self._times[self._next])

    def _begin(self, reward: float, counts: np.ndarray, now: float) -> Outbox:
        g = self.agreement.gossip_rounds
        delays = self.rng.random(g)
        self._choices = self.rng.random(g)
        # Running sums in order, as coordinator.engine.exchange_math.gossip orders activations.
        self._times = now + self.interval * np.cumsum(delays)
        self._next = 0
        self._s, self._c, self._w = reward, counts, 1.0
        self._seen: set[tuple[int, int]] = set()
        return []

    def poll(self, now: float) -> Outbox:
        out: Outbox = []
        while self.wakeup is not None and self.wakeup <= now:
            out += self._activate(self._next)
            self._next += 1
            if self._next == len(self._times):
                out.append((COORDINATOR_ID, m.RoundDone(episode=self.episode, round=self._next, module=self.module,
                                                     converged=True, value=self.estimate)))
        return out

    def _activate(self, k: int) -> Outbox:
        self.rounds += 1
        if not self.neighbours:
            return []
        j = self.neighbours[int(self._choices[k] * len(self.neighbours))]
        self._s *= 0.5
        self._w *= 0.5
        self._c = self._c * 0.5
        push = m.Gossip(episode=self.episode, seq=k, sender=self.module, s_reward=self._s, weight=self._w,
                        experience=encode_counts(self._c))
        return [(j, push)]

    def _restricted(self, now: float) -> Outbox:
        self._take_cut(self._cut[0])  # no rounds: a lost neighbour is dropped at once
        return []

    def _tick(self, r: int, now: float) -> Outbox:
        if r != END_ROUND:
            return self._reject("unexpected round tick")
        self.done = True
        return []

    def _receive(self, msg: m.Gossip, now: float) -> Outbox:
        if msg.sender not in self.neighbours:
            return self._reject("not a neighbour")
        if (msg.sender, msg.seq) in self._seen:
            return self._reject("duplicate")
        try:
            counts = m.experience_of(msg)
        except ProtocolError:
            return self._reject("bad experience")
        self._seen.add((msg.sender, msg.seq))
        self._s += msg.s_reward
        self._w += msg.weight
        self._c = self._c + counts
        return []

    def _result(self) -> tuple[float, np.ndarray]:
        return self.estimate, self._c / self._w
