"""One robot module's side of the run, sans-IO: messages in, messages out.

Core objects: ``ModuleNode`` (``handle(message, now)`` and ``poll(now)``,
each returning a list of ``Outgoing``) and ``Outgoing`` (a message and where
it goes: ``protocol.messages.COORDINATOR_ID`` or a module's id). The process
(``module_node.process``) moves the bytes; this class decides.

What a module knows: its id, its condition, its own streams, its face
neighbours and cell parity (``Neighbours``, ``Placement``) and what it is
told; nothing global.

Per episode: ``EpisodeStart`` begins the learner's episode; every ``Observe``
/ ``ObserveAll`` is answered with an ``Act`` (a repeated question for the
same step reuses that step's uniform); ``EpisodeEnd`` gives the module its
own displacement R_i and the oracle mean dx, and then, by condition:

- ``dgaps``: update with R_i; ``dgaps-mean``: update with dx;
- ``central``: send the episode's history to the coordinator
  (``ExperienceShare``), which answers with the summed counters of every
  module and dx (``ExperienceShare`` from sender -1); update the shared
  theta with them (every module holds the same copy);
- every other condition: its exchange core (``module_node.exchange``) starts
  with R_i, the counters and the faces of the episode-end ``Placement``;
  neighbours' exchange messages and the coordinator's ``RoundTick``s go to
  the core, what it returns is sent, and once the core is done the module
  updates with the core's (reward, counters). agree-step's core also gets a
  ``Placement`` after every time step (the step's displacement and faces).

Where the condition averages parameters (params, params-agree), the update
is followed by the parameter core (``module_node.parameter_averaging``):
it starts with the updated theta and the episode-end faces, takes the
neighbours' ``ParameterShare``s and the ticks of the parameter rounds
(``PARAMETER_ROUND`` on), and its averaged theta becomes the learner's. The
node then reports ``UpdateDone``. ``Shutdown`` ends the node (``stopped``).

Faults (docs/explanation/faults.md): a ``Neighbours`` of the running episode is a loss
notice (a face neighbour died or hung): the core exchanges only with the
listed ones from the notice's round on. An ``ObserveAll`` that marks this
module dead (-1) means the coordinator counts it lost (it was hung, or too
slow): the node sets ``wants_hello`` once per episode, and the process says
Hello again to rejoin (its Hello says ``episodes_done``). Under central a
rejoining node gets the shared updates it missed as ``SharedUpdate``s, one
per episode in order, and applies them with their own alpha and beta. A
node made from a checkpoint starts at ``episodes_done``. Every ``ProtocolError`` it raises has a ``reason`` (one of
``REJECT_REASONS``) for the process's counters.
"""

import msgspec

from module_node.exchange import END_ROUND, PARAMETER_ROUND, ExchangeCore
from module_node.parameter_averaging import ParameterCore
from module_node.learner import Learner
from module_node.lies import Lie
from protocol import experience
from protocol.experience import Payload
from protocol import messages as m
from protocol.messages import COORDINATOR_ID, NO_FACE, Placement
from protocol.errors import ProtocolError
from scenarios.conditions import CONDITIONS


UPLOAD_SCHEME = "history"
"""Experience sent to the coordinator for central: the raw (o, a) sequence, the cheapest to code."""

_EXCHANGE_KINDS = (m.RewardShare, m.ExperienceShare, m.Flood, m.Gossip)
_OBSERVE_KINDS = (m.Observe, m.ObserveAll)
REJECT_REASONS = ("stale", "early", "duplicate", "misaddressed", "unexpected")
"""Why the node refuses a message: an old episode, a later one, a repeat, another module's, out of place."""


def _refuse(reason: str, text: str) -> ProtocolError:
    return ProtocolError(text, reason=reason)


# One is made for every message sent: a Struct is made in a sixth of a dataclass's time.
class Outgoing(msgspec.Struct, frozen=True, gc=False):
    """A message and its destination: COORDINATOR_ID or a module id."""

    to: int
    """COORDINATOR_ID (-1) or the id of the module it is for."""
    message: m.Message
    """The message."""


class ModuleNode:
    """Module `module`'s protocol state under `condition`, learning with `learner` (and `core`)."""

    def __init__(self, module: int, condition: str, learner: Learner, core: ExchangeCore | None = None,
                 *, parameter_core: ParameterCore | None = None, episodes_done: int = 0, lie: Lie | None = None):
        if condition not in CONDITIONS:
            raise ValueError(f"condition {condition!r} is not one of {', '.join(CONDITIONS)}")
        self.rule = CONDITIONS[condition]
        """The condition's row: what the node learns from and who exchanges."""
        needs_core = self.rule.module_exchange
        if needs_core != (core is not None):
            raise ValueError(f"condition {condition} {'needs' if needs_core else 'has no'} exchange core")
        if parameter_core is not None and not self.rule.averages_parameters:
            raise ValueError(f"condition {condition} averages no parameters")
        self.module = module
        self.condition = condition
        self.learner = learner
        self.core = core
        self.parameter_core = parameter_core
        self.lie = lie
        """What this module shares instead of its own values, if it lies (module_node.lies)."""
        self.neighbours: tuple[int, ...] = ()
        self.registered = False
        self.stopped: str | None = None
        self.episodes_done = episodes_done
        self.learned: list[list[int]] = []
        """The episodes whose update its theta has had, as [first, last] runs (kept in its checkpoints)."""
        self.wants_hello = False
        """The coordinator counts this module lost: say Hello again (the process clears it)."""
        self._episode = episodes_done - 1
        self._hello_episode = -1
        self._ended = False
        self._placement: Placement | None = None
        self._updated = episodes_done - 1  # the last episode whose own update the learner has had

    def hello(self, pid: int) -> Outgoing:
        """The Hello to send (again, until the coordinator's Neighbours arrives)."""
        return Outgoing(COORDINATOR_ID, m.Hello(module=self.module, pid=pid, episodes_done=self.episodes_done))

    @property
    def wakeup(self) -> float | None:
        """When ``poll`` wants to be called (the core's own timer; None: never)."""
        return None if self.core is None else self.core.wakeup

    def poll(self, now: float) -> list[Outgoing]:
        if self.core is None:
            return []
        return self._after_core(self.core.poll(now), now)

    def handle(self, msg: m.Message, now: float) -> list[Outgoing]:
        """React to one message; ProtocolError for a message that does not fit the state."""
        if isinstance(msg, _EXCHANGE_KINDS) and msg.sender != COORDINATOR_ID:  # the most frequent first
            if self.core is None:
                raise _refuse("unexpected", f"{msg.kind} from module {msg.sender}: {self.condition} exchanges nothing")
            return self._after_core(self.core.handle(msg, now), now)
        if isinstance(msg, _OBSERVE_KINDS):
            return self._observe(msg)
        if isinstance(msg, Placement):
            return self.place(msg, now)
        if self._for_parameters(msg):
            return self._after_parameters(
                self.parameter_core.tick(msg, now) if isinstance(msg, m.RoundTick) else self.parameter_core.handle(msg, now))
        if isinstance(msg, m.RoundTick):
            if self.core is None:
                raise _refuse("unexpected", f"RoundTick: {self.condition} has no exchange rounds")
            return self._after_core(self.core.tick(msg, now), now)
        if isinstance(msg, m.EpisodeStart):
            if msg.episode <= self._episode:
                raise _refuse("stale", f"EpisodeStart {msg.episode} after episode {self._episode}")
            self._episode = msg.episode
            self._ended = False
            self.learner.begin(msg.episode, msg.alpha, msg.beta, msg.steps)
            return []
        if isinstance(msg, m.EpisodeEnd):
            self._check_mine(msg.module, msg)
            self._check_episode(msg.episode, msg)
            if self._ended:
                raise _refuse("duplicate", f"second EpisodeEnd for episode {msg.episode}")
            self._ended = True
            return self._episode_end(msg, now)
        if isinstance(msg, m.ExperienceShare):
            return self._central_update(msg)
        if isinstance(msg, m.SharedUpdate):
            return self._catch_up(msg)
        if isinstance(msg, m.Neighbours):
            self._check_mine(msg.module, msg)
            exchanging = (self.core is not None and self.core.episode == msg.episode) or (
                self.parameter_core is not None and self._ended)
            if msg.episode == self._episode and exchanging:
                # A loss notice during this episode's exchange.
                self.neighbours = tuple(j for j in self.neighbours if j in msg.neighbours)
                out = [] if self.core is None else self._after_core(self.core.restrict(msg.neighbours, msg.round, now),
                                                                    now)
                if self.parameter_core is not None:
                    out += self._after_parameters(self.parameter_core.restrict(
                        msg.neighbours, max(0, msg.round - PARAMETER_ROUND), now))
                return out
            if msg.episode <= self._episode:
                raise _refuse("stale", f"Neighbours for episode {msg.episode} during episode {self._episode}")
            self.neighbours = tuple(msg.neighbours)
            self.registered = True
            return []
        if isinstance(msg, m.Shutdown):
            self.stopped = msg.reason
            return []
        raise _refuse("unexpected", f"module {self.module} does not expect {msg.kind} here")

    def place(self, msg: Placement, now: float) -> list[Outgoing]:
        """Where this module stands: after a step (agree-step) or at the episode's end."""
        self._check_mine(msg.module, msg)
        self._check_episode(msg.episode, msg)
        if self.core is None and self.parameter_core is None:
            raise _refuse("unexpected", f"Placement: {self.condition} exchanges nothing")
        self._placement = msg
        self.neighbours = tuple(j for j in msg.faces if j != NO_FACE)
        if msg.step < len(self.learner.actions):
            if not self.rule.per_step:
                raise _refuse("unexpected", f"Placement after step {msg.step}: only agree-step agrees per step")
            faces, parity = self._faces()
            return self._after_core(self.core.step(msg.episode, msg.step, msg.displacement, faces, parity, now), now)
        return []

    # -- steps -----------------------------------------------------------------
    def _observe(self, msg) -> list[Outgoing]:
        self._check_episode(msg.episode, msg)
        if isinstance(msg, m.Observe):
            self._check_mine(msg.module, msg)
            o = msg.observation
        else:
            if self.module >= len(msg.observations):
                raise _refuse("misaddressed",
                              f"ObserveAll has {len(msg.observations)} observations, none for module {self.module}")
            o = msg.observations[self.module]
            if o < 0:
                # The coordinator counts this module lost: ask to rejoin, once per episode.
                if self.registered and self._hello_episode < msg.episode:
                    self._hello_episode = msg.episode
                    self.wants_hello = True
                return []
        if not 0 <= msg.step < len(self.learner.actions):
            raise _refuse("unexpected", f"step {msg.step} outside 0..{len(self.learner.actions) - 1}")
        a = self.learner.decide(msg.step, o)
        return [Outgoing(COORDINATOR_ID, m.Act(episode=msg.episode, step=msg.step, module=self.module, action=a))]

    # -- episode end -----------------------------------------------------------
    def _episode_end(self, msg: m.EpisodeEnd, now: float) -> list[Outgoing]:
        reward, history = msg.reward, None
        if self.lie is not None and self.lie.active(msg.episode):
            reward, history = self.lie.apply(msg.episode, msg.reward, self.learner.history())
        counts = None if history is None else experience.counts_from_history(history)
        if self.rule.exchange == "central":
            share = m.ExperienceShare(
                episode=msg.episode, round=0, sender=self.module, reward=reward,
                experience=Payload.of(self.learner.history() if history is None else history, UPLOAD_SCHEME))
            return [Outgoing(COORDINATOR_ID, share)]
        if (self.core is not None or self.parameter_core is not None) and (
                self._placement is None or self._placement.episode != msg.episode):
            raise _refuse("unexpected", f"EpisodeEnd of episode {msg.episode} before its Placement")
        if self.core is None:
            return self._learn(reward if self.rule.reward == "own" else msg.mean_reward, counts, now)
        faces, parity = self._faces()
        self.core.pinned = history is not None
        out = self.core.start(msg.episode, reward, self.learner.counts() if counts is None else counts, faces,
                              parity, now)
        return self._after_core(out, now)

    def _faces(self):
        p = self._placement
        return tuple(None if j == NO_FACE else j for j in p.faces), p.parity

    def _after_core(self, outbox, now: float) -> list[Outgoing]:
        out = [Outgoing(to, msg) for to, msg in outbox]
        if self.core.done and self._ended and self.core.episode == self._episode and self._updated < self._episode \
                and self.episodes_done <= self._episode:
            out += self._learn(*self.core.result(), now)
        return out

    def _learn(self, reward: float, counts, now: float) -> list[Outgoing]:
        """The episode's own update; then the parameter rounds, or UpdateDone."""
        self._updated = self._episode
        self.learner.update(reward, counts)
        if self.parameter_core is None:
            return self._done(self._episode)
        faces, parity = self._faces()
        faces = tuple(j if j in self.neighbours else None for j in faces)  # less any lost since the Placement
        return self._after_parameters(
            self.parameter_core.start(self._episode, reward, self.learner.theta, faces, parity, now))

    def _after_parameters(self, outbox) -> list[Outgoing]:
        out = [Outgoing(to, msg) for to, msg in outbox]
        core = self.parameter_core
        if core.done and core.episode == self._episode and self._updated == self._episode \
                and self.episodes_done <= self._episode:
            self.learner.theta = core.result()[1]
            out += self._done(self._episode)
        return out

    def _for_parameters(self, msg: m.Message) -> bool:
        """The message belongs to the parameter rounds (a share, or a tick of a parameter round)."""
        if isinstance(msg, m.ParameterShare):
            if self.parameter_core is None:
                raise _refuse("unexpected", f"{msg.kind} from module {msg.sender}: {self.condition} averages no theta")
            return True
        return (isinstance(msg, m.RoundTick) and self.parameter_core is not None
                and PARAMETER_ROUND <= msg.round < END_ROUND)

    def _central_update(self, msg: m.ExperienceShare) -> list[Outgoing]:
        self._check_episode(msg.episode, msg)
        if self.rule.exchange != "central" or not self._ended or self.episodes_done > msg.episode:
            raise _refuse("duplicate" if self.episodes_done > msg.episode else "unexpected",
                          f"summed counters for episode {msg.episode} were not asked for")
        self.learner.update(msg.reward, m.experience_of(msg))
        return self._done(msg.episode)

    def _catch_up(self, msg: m.SharedUpdate) -> list[Outgoing]:
        """One missed update of the shared theta, in order; nothing to report (the coordinator waits for none)."""
        if not self.rule.shared:
            raise _refuse("unexpected", f"SharedUpdate: {self.condition} shares no theta")
        if msg.episode != self.episodes_done:
            raise _refuse("stale" if msg.episode < self.episodes_done else "early",
                          f"SharedUpdate of episode {msg.episode}, the next missed is {self.episodes_done}")
        self.learner.apply(msg.alpha, msg.beta, msg.reward, m.experience_of(msg))
        self._learned(msg.episode)
        return []

    def _learned(self, episode: int) -> None:
        self.episodes_done = episode + 1
        if self.learned and self.learned[-1][1] == episode - 1:
            self.learned[-1][1] = episode
        else:
            self.learned.append([episode, episode])

    def _done(self, episode: int) -> list[Outgoing]:
        self._learned(episode)
        return [Outgoing(COORDINATOR_ID, m.UpdateDone(episode=episode, module=self.module))]

    # -- checks ----------------------------------------------------------------
    def _check_mine(self, module: int, msg) -> None:
        if module != self.module:
            raise _refuse("misaddressed", f"{type(msg).__name__} for module {module} reached module {self.module}")

    def _check_episode(self, episode: int, msg) -> None:
        if episode != self._episode:
            raise _refuse("stale" if episode < self._episode else "early",
                          f"{type(msg).__name__} for episode {episode} during episode {self._episode}")
