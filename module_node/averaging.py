"""Synchronous averaging rounds, one module's side (agree-end, agree-rc; docs/explanation/model.md, "The conditions").

Core objects: ``AveragingCore`` (the state machine); the pairwise matching
(``partner_face``, ``PAIRWISE_STREAK``) and the reporting rule's
``REPORT_EVERY`` are ``module_node.agreement_math``'s, shared with the fast
engine. Interface:
``module_node.exchange``; semantics: docs/explanation/agreement.md.

Round r: the module sends its value x (agree-rc: with its counters C) to
its partners of the round, and when every partner's share of round r has
arrived it updates and reports ``RoundDone(r, converged, x)``:

- ``update = "neighbors"``: the partners are all face neighbours, and
  x <- (x + sum_j x_j) / (1 + |N|), summed in N, E, S, W order;
- ``update = "pairwise"``: the partner is the one on face
  ``partner_face(r, x mod 2, y mod 2)`` (matching r mod 4), if any, and
  x <- (x + x_j) / 2; an unmatched module keeps x and is done at once.

C is averaged with the same weights. Defences (``agreement.bounds``,
``agreement.trim``): a share whose reward no episode allows (|R| > T) is
rejected and its sender left out of every later round of the episode (it is
still sent shares, so its own rounds go on); with ``trim`` and three or more
shares in a round, the largest above x and the smallest below it are left
out (``module_node.agreement_math.trim_keep``). A lying module
(``pinned``) keeps its x and C in every round, and keeps a share of any
later round (neighbours that leave it out do not wait for it, and run ahead). ``converged`` is the module's own test:
|x_new - x_old| < tolerance in this round (pairwise: in each of the last
``PAIRWISE_STREAK`` rounds, a full cycle of matchings).

Rounds are paced by the shares (docs/explanation/agreement.md, "The clock and the
cores' protocol"): ``RoundTick(episode, 0)`` opens round 0, and from then on a module
opens round r + 1 by itself as soon as it knows round r was not the last:
when it did not converge in round r itself (the exchange ends only after a
round in which every module converged), or when a partner's share of a
later round arrives (that partner knew). A module that converged waits for
either, or for the coordinator's ``RoundTick(r + 1)``, which its clock sends
once every report of round r is in and some module did not converge. A
share for a later round is kept until that round opens. A tick for a round
the module has already opened changes nothing; a tick that comes while a
round is still open (the clock's round timeout: a share never came) closes
that round with the shares that arrived and reports it late (``RoundDone``
of the closed round, not converged: the clock has moved on and only counts
it, but the coordinator hears that the module is alive; docs/explanation/faults.md).

Reports: a finished round is reported (``RoundDone``) when the module
converged in it, when it is every ``REPORT_EVERY``-th round or the last one
(``max_rounds``), or late as above; a round it did not converge in is
otherwise not reported, and the clock takes the module's next report as
saying so (``coordinator.core.exchange_clock``).
"""

import math

import numpy as np

from module_node.agreement_math import PAIRWISE_STREAK, REPORT_EVERY, partner_face, trim_keep
from module_node.exchange import EARLY_LIMIT, END_ROUND, ExchangeCore, Outbox, encode_counts
from protocol.messages import COORDINATOR_ID
from protocol import messages as m
from protocol.experience import TABLE_SHAPE
from protocol.errors import ProtocolError
from scenarios.conditions import Condition
from scenarios.loader import Agreement


class AveragingCore(ExchangeCore):
    """Neighbour or pairwise averaging of the reward (and, with counters, of C)."""

    def __init__(self, module: int, agreement: Agreement, *, counters: bool, reward_bound: float = math.inf):
        super().__init__(module, agreement)
        self.counters = counters
        self.reward_bound = reward_bound
        """Shares whose reward exceeds this in size are rejected (inf: no bounds)."""
        self.pairwise = agreement.update == "pairwise"
        self.tolerance = agreement.stop_tolerance
        self.accepts = (m.ExperienceShare,) if counters else (m.RewardShare,)
        self._need = PAIRWISE_STREAK if self.pairwise else 1
        self._reset(0.0, np.zeros(TABLE_SHAPE))

    @classmethod
    def for_condition(cls, rule: Condition, module: int, agreement: Agreement, *, reward_bound: float = math.inf,
                      **_) -> "AveragingCore":
        return cls(module, agreement, counters=rule.counters == "exchange", reward_bound=reward_bound)

    @property
    def value(self) -> float:
        """The current reward estimate x."""
        return self._x

    def _reset(self, value: float, counts: np.ndarray) -> None:
        self._x = value
        self._counts = counts
        self._payload: bytes | None = None
        self._round = -1
        self._finished = True
        self._inbox: dict[int, dict[int, tuple[float, np.ndarray | None]]] = {}
        self._streak = 0
        self._due = -1  # the latest round this module knows it may open
        self._left_out: set[int] = set()  # neighbours whose share was implausible this episode

    def partners(self, r: int) -> tuple[int, ...]:
        """The modules this one exchanges with in round r."""
        if not self.pairwise:
            return self.neighbours
        j = self.faces[partner_face(r, self.position[0] & 1, self.position[1] & 1)]
        return () if j is None else (j,)

    # -- the algorithm ---------------------------------------------------------
    def _begin(self, reward: float, counts: np.ndarray, now: float) -> Outbox:
        self._reset(reward, counts)
        return []

    def _tick(self, r: int, now: float) -> Outbox:
        if r == END_ROUND:
            self._close()
            self.done = True
            return []
        if r <= self._round:
            return []  # the shares opened that round before the clock did
        self._due = max(self._due, r)
        return self._close() + self._open(r) + self._advance()

    def _continues(self, r: int) -> bool:
        """Round r, just finished by this module, was not the exchange's last (this module knows by itself)."""
        return self._streak < self._need and r + 1 < self.agreement.round_limit

    def _may_open(self, r: int) -> bool:
        """Round r exists for this module (a round the clock can tick)."""
        return r < self.agreement.round_limit

    def _advance(self) -> Outbox:
        """Open the rounds known to be due, one after the other, while each finishes at once."""
        out: Outbox = []
        while self._finished and self._round < self._due and self._may_open(self._round + 1):
            out += self._open(self._round + 1)
        return out

    def _open(self, r: int) -> Outbox:
        self._take_cut(r)
        self._round = r
        self._finished = False
        partners = self.partners(r)
        # Shares of this round that came before the tick were kept unchecked.
        early = self._inbox.pop(r, {})
        self._inbox = {k: v for k, v in self._inbox.items() if k > r}
        box = {}
        for sender, share in early.items():
            if sender in partners:
                box[sender] = share
            else:
                self._reject("not a partner this round")
        self._inbox[r] = box
        if not partners:
            return self._try_finish()
        if self.counters:
            if self._payload is None:  # unchanged counters (unmatched last round) keep their bytes
                self._payload = encode_counts(self._counts)
            share = m.ExperienceShare(episode=self.episode, round=r, sender=self.module, reward=self._x,
                                      experience=self._payload)
        else:
            share = m.RewardShare(episode=self.episode, round=r, sender=self.module, value=self._x)
        return [(j, share) for j in partners] + self._try_finish()

    def _receive(self, msg, now: float) -> Outbox:
        r = msg.round
        if r < self._round or (r == self._round and self._finished):
            return self._reject("stale round")
        if r > self._round + 1 and not self.pairwise and not self.pinned:
            # A neighbour opens round r + 1 only with this module's share of round r.
            return self._reject("round ahead of the clock")
        if r == self._round and msg.sender not in self.partners(r):
            return self._reject("not a partner this round")
        if msg.sender in self._inbox.get(r, ()):
            return self._reject("duplicate")
        if r > self._round and sum(len(b) for k, b in self._inbox.items() if k > self._round) >= EARLY_LIMIT:
            return self._reject("too many early shares")
        if msg.sender in self._left_out:
            return self._reject("implausible reward")
        if abs(msg.reward if self.counters else msg.value) > self.reward_bound:
            self._left_out.add(msg.sender)
            self._reject("implausible reward")
            return self._try_finish() + self._advance() if r == self._round else []
        box = self._inbox.setdefault(r, {})
        if self.counters:
            try:
                box[msg.sender] = (msg.reward, m.experience_of(msg))
            except ProtocolError:
                return self._reject("bad experience")
        else:
            box[msg.sender] = (msg.value, None)
        if r == self._round:
            return self._try_finish() + self._advance()
        # The sender opened round r: no round before it was the last.
        self._due = max(self._due, r)
        return self._advance()

    def _try_finish(self) -> Outbox:
        if self._finished:
            return []
        box = self._inbox[self._round]
        partners = [j for j in self.partners(self._round) if j not in self._left_out]
        if any(j not in box for j in partners):
            return []
        self._finish(partners, box)
        if self._continues(self._round):
            self._due = max(self._due, self._round + 1)
        converged = self._streak >= self._need
        if not self._reports(self._round, converged):
            return []
        done = m.RoundDone(episode=self.episode, round=self._round, module=self.module,
                           converged=converged, value=self._x)
        return [(COORDINATOR_ID, done)]

    def _reports(self, r: int, converged: bool) -> bool:
        """Whether finishing round r is reported: a converged round, every REPORT_EVERY-th and the last one.

        A round not reported was not converged (the clock infers it from the
        module's next report), so the coordinator reads a few reports a
        round, not one per module."""
        return converged or (r + 1) % REPORT_EVERY == 0 or r + 1 >= self.agreement.round_limit

    def _close(self) -> Outbox:
        """Finish an open round with the shares that arrived (a partner's was lost); its late report."""
        if self._finished or self._round < 0:
            return []
        box = self._inbox[self._round]
        self._finish([j for j in self.partners(self._round) if j in box], box)
        return [(COORDINATOR_ID, m.RoundDone(episode=self.episode, round=self._round, module=self.module,
                                          converged=False, value=self._x))]

    def _finish(self, got, box) -> None:
        old = self._x
        if self.agreement.trim and not self.pairwise:
            keep = np.ones(len(got), dtype=np.bool_)
            trim_keep(old, np.array([box[j][0] for j in got]), len(got), keep, False)
            got = [j for j, k in zip(got, keep) if k]
        # Same operations in the same order as coordinator.engine.exchange_math.mix_round.
        if self.pinned:
            new = old
        elif self.pairwise and got:
            value, counts = box[got[0]]
            new = (old + value) / 2.0
            if self.counters:
                self._counts = (self._counts + counts) / 2.0
                self._payload = None
        elif not self.pairwise:
            total = old
            for j in got:
                total += box[j][0]
            new = total / (1.0 + len(got))
            if self.counters and got:
                acc = self._counts.copy()
                for j in got:
                    acc += box[j][1]
                self._counts = acc / (1.0 + len(got))
                self._payload = None
        else:
            new = old
        self._streak = self._streak + 1 if abs(new - old) < self.tolerance else 0
        self._x = new
        self.rounds += 1
        self._finished = True
        self._inbox.pop(self._round, None)

    def _result(self) -> tuple[float, np.ndarray]:
        return self._x, self._counts.copy()
