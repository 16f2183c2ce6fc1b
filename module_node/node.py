"""One robot module's side of the run, sans-IO: messages in, messages out.

Core objects: ``ModuleNode`` (``handle(message, now) -> list[Outgoing]``),
``Outgoing`` (a message and where it goes) and ``COORDINATOR`` (the
coordinator's address; a module's address is its id). The process
(``module_node.process``) moves the bytes; this class decides.

What a module knows: its id, its condition, its own decision stream, its
face neighbours (from ``Neighbours``) and what it is told; nothing global.

Per episode: ``EpisodeStart`` begins the learner's episode; every ``Observe``
/ ``ObserveAll`` is answered with an ``Act`` (a repeated question for the
same step reuses that step's uniform); ``EpisodeEnd`` gives the module its
own displacement R_i and the oracle mean dx, and then, by condition:

- ``dgaps``: update with R_i; ``dgaps-mean``: update with dx;
- ``central``: send the episode's history to the coordinator
  (``ExperienceShare``), which answers with the summed counters of every
  module and dx (``ExperienceShare`` from sender -1); update the shared theta
  with them (every module holds the same copy);

and report ``UpdateDone``. ``Shutdown`` ends the node (``stopped``).
"""

from dataclasses import dataclass

import numpy as np

from module_node.learner import Learner
from protocol import experience
from protocol import messages as m
from protocol.errors import ProtocolError

COORDINATOR = -1
"""The coordinator's address in an Outgoing (a module's address is its id)."""

CONDITIONS = ("dgaps", "dgaps-mean", "central")
"""The conditions this node runs (the ones without module-to-module exchanges)."""

UPLOAD_SCHEME = "history"
"""Experience sent to the coordinator for central: the raw (o, a) sequence, the cheapest to code."""


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message and its destination: COORDINATOR or a module id."""

    to: int
    """COORDINATOR (-1) or the id of the module it is for."""
    message: m.Message
    """The message."""


class ModuleNode:
    """Module `module`'s protocol state under `condition`, learning with `learner`."""

    def __init__(self, module: int, condition: str, learner: Learner):
        if condition not in CONDITIONS:
            raise ValueError(f"condition {condition!r} is not one of {', '.join(CONDITIONS)}")
        self.module = module
        self.condition = condition
        self.learner = learner
        self.neighbours: tuple[int, ...] = ()
        self.registered = False
        self.stopped: str | None = None
        self.episodes_done = 0
        self._episode = -1
        self._ended = False

    def hello(self, pid: int) -> Outgoing:
        """The Hello to send (again, until the coordinator's Neighbours arrives)."""
        return Outgoing(COORDINATOR, m.Hello(module=self.module, pid=pid))

    def handle(self, msg: m.Message, now: float) -> list[Outgoing]:
        """React to one message; ProtocolError for a message that does not fit the state."""
        if isinstance(msg, m.Observe | m.ObserveAll):
            return self._observe(msg)
        if isinstance(msg, m.EpisodeStart):
            if msg.episode <= self._episode:
                raise ProtocolError(f"EpisodeStart {msg.episode} after episode {self._episode}")
            self._episode = msg.episode
            self._ended = False
            self.learner.begin(msg.episode, msg.alpha, msg.beta, msg.steps)
            return []
        if isinstance(msg, m.EpisodeEnd):
            self._check_mine(msg.module, msg)
            self._check_episode(msg.episode, msg)
            if self._ended:
                raise ProtocolError(f"second EpisodeEnd for episode {msg.episode}")
            self._ended = True
            return self._episode_end(msg)
        if isinstance(msg, m.ExperienceShare) and msg.sender == COORDINATOR:
            return self._central_update(msg)
        if isinstance(msg, m.Neighbours):
            self._check_mine(msg.module, msg)
            self.neighbours = tuple(msg.neighbours)
            self.registered = True
            return []
        if isinstance(msg, m.Shutdown):
            self.stopped = msg.reason
            return []
        raise ProtocolError(f"module {self.module} does not expect {msg.kind} here")

    # -- steps -----------------------------------------------------------------
    def _observe(self, msg) -> list[Outgoing]:
        self._check_episode(msg.episode, msg)
        if isinstance(msg, m.Observe):
            self._check_mine(msg.module, msg)
            o = msg.observation
        else:
            if self.module >= len(msg.observations):
                raise ProtocolError(f"ObserveAll has {len(msg.observations)} observations, none for module {self.module}")
            o = msg.observations[self.module]
            if o < 0:
                return []  # this module is out of the step (dead)
        if not 0 <= msg.step < len(self.learner.actions):
            raise ProtocolError(f"step {msg.step} outside 0..{len(self.learner.actions) - 1}")
        a = self.learner.decide(msg.step, o)
        return [Outgoing(COORDINATOR, m.Act(episode=msg.episode, step=msg.step, module=self.module, action=a))]

    # -- episode end -----------------------------------------------------------
    def _episode_end(self, msg: m.EpisodeEnd) -> list[Outgoing]:
        if self.condition == "central":
            share = m.ExperienceShare(
                episode=msg.episode, round=0, sender=self.module, reward=msg.reward,
                experience=experience.encode(self.learner.history(), UPLOAD_SCHEME))
            return [Outgoing(COORDINATOR, share)]
        self.learner.update(msg.reward if self.condition == "dgaps" else msg.mean_reward)
        return self._done(msg.episode)

    def _central_update(self, msg: m.ExperienceShare) -> list[Outgoing]:
        self._check_episode(msg.episode, msg)
        if self.condition != "central" or not self._ended:
            raise ProtocolError(f"summed counters for episode {msg.episode} were not asked for")
        counts = experience.decode(msg.experience)
        self.learner.update(msg.reward, counts)
        return self._done(msg.episode)

    def _done(self, episode: int) -> list[Outgoing]:
        self.episodes_done = episode + 1
        return [Outgoing(COORDINATOR, m.UpdateDone(episode=episode, module=self.module))]

    # -- checks ----------------------------------------------------------------
    def _check_mine(self, module: int, msg) -> None:
        if module != self.module:
            raise ProtocolError(f"{msg.kind} for module {module} reached module {self.module}")

    def _check_episode(self, episode: int, msg) -> None:
        if episode != self._episode:
            raise ProtocolError(f"{msg.kind} for episode {episode} during episode {self._episode}")
