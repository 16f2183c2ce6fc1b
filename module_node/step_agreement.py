"""Per-step reward agreement, one module's side (agree-step; docs/explanation/model.md, "The conditions").

Core object: ``StepAgreementCore``. Interface: ``module_node.exchange``;
semantics: docs/explanation/agreement.md.

The estimate x starts at 0 with the episode. After time step t the module
is told its x-displacement in that step and its faces then
(``step(episode, t, displacement, neighbours, position, now)``): x gains the
displacement, and the coordinator's clock runs the k = step_exchanges rounds
t*k .. t*k + k - 1, each exactly an ``AveragingCore`` round (neighbour or
pairwise, per ``update``; reward only) on the configuration of that step:
the clock's tick opens round t*k, and the module opens the step's later
rounds by itself as it finishes each (every round of a step runs). There is no convergence test and no end tick: ``start`` at the episode's
end closes the exchange, and the module learns from x with its own counters.
A tick for a later step than the module has been told of waits for that
step's ``step`` call.
"""

from collections.abc import Sequence

import numpy as np

from module_node.averaging import AveragingCore
from module_node.exchange import END_ROUND, Outbox
from protocol.errors import MisuseError
from protocol.experience import TABLE_SHAPE
from scenarios.conditions import Condition
from scenarios.loader import Agreement


class StepAgreementCore(AveragingCore):
    """x = own displacement so far, averaged k rounds after every step."""

    def __init__(self, module: int, agreement: Agreement):
        super().__init__(module, agreement, counters=False)
        self.k = agreement.step_exchanges
        self._step = -1
        self._waiting: list[int] = []

    @classmethod
    def for_condition(cls, rule: Condition, module: int, agreement: Agreement, **_) -> "StepAgreementCore":
        return cls(module, agreement)  # reward only: no counters flag

    def step(self, episode: int, step: int, displacement: float, neighbours: Sequence[int | None],
             position: Sequence[int], now: float) -> Outbox:
        """Time step ``step`` of ``episode`` is over: add the displacement, take the new faces."""
        if episode != self.episode:
            self._enter(episode, neighbours, position)
            self._reset(0.0, np.zeros(TABLE_SHAPE))
            self._step = -1
            self._waiting = []
        else:
            self._close()
            self._set_faces(neighbours, position)
        if step <= self._step:
            raise MisuseError(f"module {self.module}: step {step} does not follow {self._step}")
        self._step = step
        self._x += float(displacement)
        out = self._replay(now)
        due = [r for r in self._waiting if r // self.k <= step]
        self._waiting = [r for r in self._waiting if r // self.k > step]
        for r in sorted(due):
            out += self._tick(r, now)
        return out + self._advance()

    def _continues(self, r: int) -> bool:
        return (r + 1) % self.k != 0  # every round of a step runs; the next step's first waits for its tick

    def _reports(self, r: int, converged: bool) -> bool:
        return True  # the fixed clock closes every round of a step by its reports

    def _may_open(self, r: int) -> bool:
        return r // self.k <= self._step

    def start(self, episode: int, reward: float, counts, neighbours: Sequence[int | None],
              position: Sequence[int], now: float) -> Outbox:
        """The episode is over: close the last round; learn from x (``reward`` is not used)."""
        if episode != self.episode:
            self._enter(episode, neighbours, position)
            self._reset(0.0, np.zeros(TABLE_SHAPE))
        table = np.array(counts, dtype=np.float64)
        if table.shape != TABLE_SHAPE:
            raise MisuseError(f"counts must be {TABLE_SHAPE}, got {table.shape}")
        self._close()
        self._counts = table
        self._waiting = []
        self.done = True
        return []

    def _tick(self, r: int, now: float) -> Outbox:
        if r == END_ROUND or self.k == 0:
            return self._reject("unexpected round tick")
        if r // self.k > self._step:
            if len(self._waiting) >= self.k:
                return self._reject("round ahead of the steps")
            self._waiting.append(r)
            return []
        return super()._tick(r, now)
