"""One module's side of an agreement exchange: the interface every core follows.

Core objects: ``ExchangeCore`` (the base class: episode bookkeeping, the
buffer for messages that arrive before their episode, rejection counting),
``Outbox``, ``END_ROUND`` and ``encode_counts``. The algorithms are in
``module_node.averaging`` (agree-end, agree-rc), ``module_node.step_agreement``
(agree-step), ``module_node.flooding`` (flood-id) and ``module_node.gossip``
(gossip), each importing this base; ``module_node.cores`` holds them by the
conditions table's ``exchange`` field and builds a condition's core
(``make_core``). The coordinator's side is
``coordinator.core.exchange_clock.ExchangeClock``. docs/explanation/agreement.md fixes
the semantics; the fast engine (``coordinator.engine.exchange_math``)
computes the same numbers.

Cores are sans-IO: they take messages and times and return what to send,
an ``Outbox`` = ``list[tuple[int, Message]]`` of (destination, message), the
destination being a module id or ``protocol.messages.COORDINATOR_ID``. Times are seconds on
any monotonic clock (the driver's), used only by gossip's activations.

Driving a core (what a module process does; ``coordinator.simulation.memory_bus`` does the same
in memory):

1. ``core.start(episode, reward, counts, neighbours, position, now)`` when
   the episode's moves are over (the module got its ``EpisodeEnd``):
   ``reward`` is the module's own R_i, ``counts`` its 256 x 9 counters C
   (copied), ``neighbours`` the ids of the live modules on its four faces in
   the order N, E, S, W (``None`` where a face is free or the module there is
   dead), ``position`` its lattice cell (x, y) (pairwise matchings use only
   its parity, so (x mod 2, y mod 2) will do). Send what it returns.
2. Deliver every exchange message addressed to this module to
   ``core.handle(message, now)`` and every ``RoundTick`` from the
   coordinator to ``core.tick(tick, now)``; send what they return. Messages
   of a later episode than the core's are kept (at most ``EARLY_LIMIT``) and
   replayed by the next ``start``; the rest are validated and a bad, stale,
   duplicate or foreign one is counted in ``core.rejected`` (reason -> count)
   and changes nothing. ``handle`` and ``tick`` never raise for a peer's
   message.
3. While ``core.wakeup`` is not None, call ``core.poll(now)`` once ``now``
   reaches it (gossip's own activations; the other cores never wake up).
4. When ``core.done``, ``core.result()`` is ``(reward, counts)``: the reward
   and the 256 x 9 counters to learn from; multiply alpha by alpha_scale when
   the condition's row says ``scaled``.

A neighbour lost during an exchange (docs/explanation/faults.md): the coordinator tells
the module ``core.restrict(keep, from_round, now)``, the neighbours it still
has; from round ``from_round`` on (gossip, which has no rounds: at once) the
others are no faces of it. The round in progress is not changed: a share
that never comes is waited for until the clock's timeout.

agree-step differs in step 1 (its row's ``when`` is "every step",
``Condition.per_step``): after every time step the module calls
``core.step(episode, step, displacement, neighbours, position, now)`` (its
x-displacement in that step and its faces then) and the coordinator's clock
runs k rounds; ``start`` at the episode's end only closes the episode
(its ``reward`` is not used: the estimate is). The other cores refuse
``step``.

Messages per condition (``protocol.messages``):

| condition | module -> neighbour | module -> coordinator | coordinator -> module |
|---|---|---|---|
| agree-end | ``RewardShare`` per round and partner | ``RoundDone`` per converged, every 8th and the last round | ``RoundTick`` |
| agree-step | ``RewardShare`` per round and partner | ``RoundDone`` per round | ``RoundTick`` |
| agree-rc | ``ExperienceShare`` (reward + rle counters) | ``RoundDone`` as agree-end | ``RoundTick`` |
| flood-id | ``Flood`` per (new origin, neighbour) | ``RoundDone`` for the previous round, at each tick | ``RoundTick`` |
| gossip | ``Gossip`` per activation | one ``RoundDone`` after its last activation | the end tick |

``RoundTick(episode, r)`` starts round r; ``RoundTick(episode, END_ROUND)``
ends the exchange (the core closes any open round with what it has and is
done); agree-step has no end tick (``start`` ends it). Counters travel as
``protocol.experience`` rle payloads, exact for fractional counts.
"""

# numba: compiled kernels read this file's constants.
import math
from collections import Counter
from collections.abc import Sequence

import numpy as np

from protocol.experience import TABLE_SHAPE, Payload
from protocol import messages as m
from protocol.errors import MisuseError
from scenarios.conditions import Condition
from scenarios.loader import Agreement

END_ROUND = 2**63 - 1
"""``RoundTick.round`` of the tick that ends an exchange (no round has this number)."""
PARAMETER_ROUND = 1 << 20
"""The number of the first round of parameter averaging (params, params-agree): above every round limit,
so that a tick or a report names its stage (reward rounds are numbered from 0)."""
EARLY_LIMIT = 256
"""Messages of a later episode a core keeps until its start; more are rejected."""
EXPERIENCE_SCHEME = "rle"
"""Counters on the wire."""

Outbox = list[tuple[int, m.Message]]


class ExchangeCore:
    """The bookkeeping every core shares; subclasses implement the algorithm.

    Subclasses set ``accepts`` (message classes for ``handle``) and implement
    ``_begin`` (start of an exchange), ``_tick`` (a round tick of the current
    episode), ``_receive`` (a message of the current episode, kind checked)
    and ``_result``.
    """

    accepts: tuple[type, ...] = ()

    def __init__(self, module: int, agreement: Agreement):
        if not isinstance(module, (int, np.integer)) or module < 0:
            raise MisuseError(f"module id must be a non-negative int, got {module!r}")
        self.module = int(module)
        self.agreement = agreement
        self.episode = -1
        self.done = False
        self.rounds = 0
        """Exchange rounds this core completed in the current episode."""
        self.neighbours: tuple[int, ...] = ()
        """The live face neighbours' ids, N, E, S, W order."""
        self.faces: tuple[int | None, ...] = (None,) * 4
        self.position = (0, 0)
        self.rejected: Counter[str] = Counter()
        self.pinned = False
        """This module lies this episode and keeps sharing its own value in every round (module_node.lies);
        only the averaging core iterates, so only it reads this."""
        self._early: list[m.Message] = []
        self._cut: tuple[int, frozenset[int]] | None = None

    @classmethod
    def for_condition(cls, rule: Condition, module: int, agreement: Agreement, *,
                      gossip_rng: np.random.Generator | None, gossip_interval: float,
                      reward_bound: float = math.inf) -> "ExchangeCore":
        """This core for module ``module`` under the condition ``rule`` (``module_node.cores.make_core``'s call).

        A core that takes more than the module and the settings (the
        counters flag, gossip's stream, the largest plausible reward)
        overrides this."""
        return cls(module, agreement)

    @property
    def wakeup(self) -> float | None:
        """When ``poll`` wants to be called (None: never)."""
        return None

    def poll(self, now: float) -> Outbox:
        return []

    # -- the driver's calls -------------------------------------------------
    def start(self, episode: int, reward: float, counts, neighbours: Sequence[int | None],
              position: Sequence[int], now: float) -> Outbox:
        """Begin episode ``episode``'s exchange with this module's own reward and counters."""
        self._enter(episode, neighbours, position)
        table = np.array(counts, dtype=np.float64)
        if table.shape != TABLE_SHAPE:
            raise MisuseError(f"counts must be {TABLE_SHAPE}, got {table.shape}")
        out = self._begin(float(reward), table, now)
        return out + self._replay(now)

    def tick(self, tick: m.RoundTick, now: float) -> Outbox:
        """A ``RoundTick`` from the coordinator's clock."""
        if not isinstance(tick, m.RoundTick):
            return self._reject("not a round tick")
        early = self._check_episode(tick)
        if early is not None:
            return early
        return self._tick(tick.round, now)

    def handle(self, msg: m.Message, now: float) -> Outbox:
        """An exchange message from a neighbour."""
        if not isinstance(msg, self.accepts):
            return self._reject(f"unexpected {getattr(msg, 'kind', type(msg).__name__)}")
        early = self._check_episode(msg)
        if early is not None:
            return early
        return self._receive(msg, now)

    def step(self, episode: int, step: int, displacement: float, neighbours: Sequence[int | None],
             position: Sequence[int], now: float) -> Outbox:
        """Time step ``step`` of ``episode`` is over (only a per-step condition's core agrees after a step)."""
        raise MisuseError(f"module {self.module}: {type(self).__name__} exchanges at the episode's end, not after a step")

    def restrict(self, keep, from_round: int, now: float) -> Outbox:
        """From round ``from_round`` on, exchange only with those current neighbours in ``keep``."""
        self._cut = (int(from_round), frozenset(int(j) for j in keep))
        return self._restricted(now)

    def result(self) -> tuple[float, np.ndarray]:
        """(reward, 256 x 9 counters) to learn from, once done."""
        if not self.done:
            raise MisuseError(f"module {self.module}: exchange of episode {self.episode} is not over")
        return self._result()

    # -- shared by the subclasses ------------------------------------------
    def _enter(self, episode: int, neighbours: Sequence[int | None], position: Sequence[int]) -> None:
        """Validate and take the episode number, the faces and the position."""
        if not isinstance(episode, (int, np.integer)) or episode < 0:
            raise MisuseError(f"episode must be a non-negative int, got {episode!r}")
        if episode <= self.episode:
            raise MisuseError(f"module {self.module}: episode {episode} does not follow {self.episode}")
        self.episode = int(episode)
        self.done = False
        self.rounds = 0
        self._set_faces(neighbours, position)

    def _set_faces(self, neighbours: Sequence[int | None], position: Sequence[int]) -> None:
        faces = tuple(None if j is None else int(j) for j in neighbours)
        if len(faces) != 4:
            raise MisuseError(f"neighbours must give the 4 faces N, E, S, W, got {len(faces)}")
        ids = [j for j in faces if j is not None]
        if any(j < 0 or j == self.module for j in ids) or len(set(ids)) != len(ids):
            raise MisuseError(f"module {self.module}: bad neighbours {faces}")
        x, y = (int(v) for v in position)
        self.faces = faces
        self.neighbours = tuple(ids)
        self.position = (x, y)
        self._cut = None  # new faces from the coordinator supersede a loss notice

    def _take_cut(self, r: int) -> None:
        """Apply a restriction due by round r: the lost neighbours' faces become free."""
        if self._cut is None or r < self._cut[0]:
            return
        keep = self._cut[1]
        self.faces = tuple(j if j is not None and j in keep else None for j in self.faces)
        self.neighbours = tuple(j for j in self.faces if j is not None)
        self._cut = None

    def _check_episode(self, msg) -> Outbox | None:
        """None if msg is of the current episode and the exchange is open; else what to return."""
        if msg.episode > self.episode:
            if len(self._early) >= EARLY_LIMIT:
                return self._reject("too many early messages")
            self._early.append(msg)
            return []
        if msg.episode < self.episode:
            return self._reject("stale episode")
        if self.done:
            return self._reject("after the end")
        return None

    def _replay(self, now: float) -> Outbox:
        """Deliver the kept messages of the current episode; drop older ones."""
        due = [msg for msg in self._early if msg.episode == self.episode]
        self._early = [msg for msg in self._early if msg.episode > self.episode]
        out: Outbox = []
        for msg in due:
            out += self.tick(msg, now) if isinstance(msg, m.RoundTick) else self.handle(msg, now)
        return out

    def _reject(self, reason: str) -> Outbox:
        self.rejected[reason] += 1
        return []

    # -- the algorithm ---------------------------------------------------------
    def _restricted(self, now: float) -> Outbox:
        """A restriction arrived; round-based cores apply it when its round opens (``_take_cut``)."""
        return []

    def _begin(self, reward: float, counts: np.ndarray, now: float) -> Outbox:
        raise NotImplementedError

    def _tick(self, round_: int, now: float) -> Outbox:
        raise NotImplementedError

    def _receive(self, msg: m.Message, now: float) -> Outbox:
        raise NotImplementedError

    def _result(self) -> tuple[float, np.ndarray]:
        raise NotImplementedError


def encode_counts(counts: np.ndarray) -> Payload:
    """Counters as the wire carries them, their table kept (a sender never decodes its own)."""
    return Payload.of(counts, EXPERIENCE_SCHEME)

