"""Parameter averaging, one module's side (params, params-agree; docs/explanation/agreement.md).

Core objects: ``ParameterCore`` (the state machine) and ``make_parameter_core``
(condition -> core, None where the condition keeps its theta). Interface:
``module_node.exchange``, with ``start``'s table being the module's theta
after its own update and ``result`` giving back (reward, averaged theta).

After the update, k = ``agreement.parameter_rounds`` rounds: in round j the
module sends its theta (``protocol.parameters``, the rows that hold
anything) to every face neighbour and, once every neighbour's theta of
round j is in, sets theta <- (theta + sum_j theta_j) / (1 + |N|), summed in
N, E, S, W order, as the engine does (``exchange_math.average_parameters``).
Rounds are numbered ``PARAMETER_ROUND + j``, so that a tick or a report
names this stage and not the reward rounds before it (params-agree).

Every round runs, so the module opens round 0 when it starts and round j + 1
as soon as it finishes round j; after round k - 1 it is done (no end
tick). It reports every round (``RoundDone``) to the coordinator's fixed
clock, which ticks the first round to all; a tick for a later round than
the open one (the clock's round timeout: a share never came) closes the
open round with the shares that arrived, reports it late, and opens the
ticked one. A neighbour is at most one round ahead (it opens j + 1 only
with this module's share of round j); its share is kept until then.
"""

import numpy as np

from module_node.exchange import PARAMETER_ROUND, ExchangeCore, Outbox
from protocol import messages as m
from protocol import parameters
from protocol.errors import ProtocolError
from protocol.experience import TABLE_SHAPE
from protocol.messages import COORDINATOR_ID
from scenarios.conditions import CONDITIONS
from scenarios.loader import Agreement


class ParameterCore(ExchangeCore):
    """theta averaged k rounds with every face neighbour."""

    accepts = (m.ParameterShare,)

    def __init__(self, module: int, agreement: Agreement):
        super().__init__(module, agreement)
        self.k = agreement.parameter_rounds
        self._reset(0.0, np.zeros(TABLE_SHAPE))

    def _reset(self, reward: float, theta: np.ndarray) -> None:
        self._reward = reward
        self._theta = theta
        self._round = -1
        self._finished = True
        self._inbox: dict[int, dict[int, np.ndarray]] = {}

    def tick(self, tick: m.RoundTick, now: float) -> Outbox:
        """A ``RoundTick``; the tick of a round this module ran by itself before it came changes nothing."""
        if (isinstance(tick, m.RoundTick) and tick.episode == self.episode and self.done
                and PARAMETER_ROUND <= tick.round < PARAMETER_ROUND + self.k):
            return []
        return super().tick(tick, now)

    # -- the algorithm ---------------------------------------------------------
    def _begin(self, reward: float, theta: np.ndarray, now: float) -> Outbox:
        self._reset(reward, theta)
        if self.k == 0:
            self.done = True
            return []
        return self._open(0)

    def _tick(self, r: int, now: float) -> Outbox:
        j = r - PARAMETER_ROUND
        if not 0 <= j < self.k:
            return self._reject("not a parameter round")
        if j <= self._round:
            return []  # opened already, by itself
        return self._close() + self._open(j)

    def _open(self, j: int) -> Outbox:
        self._take_cut(j)
        self._round = j
        self._finished = False
        box = {}
        for sender, theta in self._inbox.pop(j, {}).items():
            if sender in self.neighbours:
                box[sender] = theta
            else:
                self._reject("not a neighbour")
        self._inbox = {r: b for r, b in self._inbox.items() if r > j}
        self._inbox[j] = box
        if not self.neighbours:
            return self._try_finish()
        share = m.ParameterShare(episode=self.episode, round=PARAMETER_ROUND + j, sender=self.module,
                                 parameters=parameters.encode(self._theta))
        return [(i, share) for i in self.neighbours] + self._try_finish()

    def _receive(self, msg: m.ParameterShare, now: float) -> Outbox:
        j = msg.round - PARAMETER_ROUND
        if not 0 <= j < self.k:
            return self._reject("not a parameter round")
        if j < self._round or (j == self._round and self._finished):
            return self._reject("stale round")
        if j > self._round + 1:
            return self._reject("round ahead of the clock")
        if j == self._round and msg.sender not in self.neighbours:
            return self._reject("not a neighbour")
        if msg.sender in self._inbox.get(j, ()):
            return self._reject("duplicate")
        try:
            theta = m.parameters_of(msg)
        except ProtocolError:
            return self._reject("bad parameters")
        self._inbox.setdefault(j, {})[msg.sender] = theta
        return self._try_finish() if j == self._round else []

    def _try_finish(self) -> Outbox:
        if self._finished or any(i not in self._inbox[self._round] for i in self.neighbours):
            return []
        self._finish()
        out = [self._report(converged=True)]
        if self._round + 1 < self.k:
            return out + self._open(self._round + 1)
        self.done = True
        return out

    def _close(self) -> Outbox:
        """Finish the open round with the shares that arrived (a neighbour's was lost); its late report."""
        if self._finished or self._round < 0:
            return []
        self._finish()
        return [self._report(converged=False)]

    def _report(self, converged: bool):
        return (COORDINATOR_ID, m.RoundDone(episode=self.episode, round=PARAMETER_ROUND + self._round,
                                            module=self.module, converged=converged, value=self._reward))

    def _finish(self) -> None:
        box = self._inbox.pop(self._round)
        got = [i for i in self.neighbours if i in box]
        if got:
            # Same operations in the same order as coordinator.engine.exchange_math.average_parameters.
            acc = self._theta.copy()
            for i in got:
                acc += box[i]
            self._theta = acc / (1.0 + len(got))
        self.rounds += 1
        self._finished = True

    def _result(self) -> tuple[float, np.ndarray]:
        return self._reward, self._theta.copy()


def make_parameter_core(condition: str, module: int, agreement: Agreement) -> ParameterCore | None:
    """The parameter averaging core of ``module`` under ``condition`` (None: it keeps its theta, or k = 0)."""
    rule = CONDITIONS[condition]
    if not rule.averages_parameters or agreement.parameter_rounds == 0:
        return None
    return ParameterCore(module, agreement)
