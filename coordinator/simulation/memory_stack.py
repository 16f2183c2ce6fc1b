"""A whole distributed run in memory: the coordinator's core and N module nodes, messages as bytes, virtual time.

Core objects: ``MemoryStack`` (one run: ``run`` to the end, or ``run_until``
a checkpoint; ``kill`` a module, ``restart`` it; ``result``), ``Saved`` (a module's
checkpoint in memory) and ``untimed_config`` (a run whose timeouts never fire
while every module answers). It wires ``coordinator.core.coordinator_core``
to one ``module_node.node.ModuleNode`` per module, each with its
``Learner`` and its exchange core made as a module process makes them
(``module_node.cores.make_core``, the run's streams of
``protocol.streams``), with no process, socket or file: the coordinator's
``Send`` reaches one node, its ``Broadcast`` every node, a node's outgoing
message the module or the coordinator it names. Every message is encoded
and decoded on the way (``protocol.messages``), so the wire form is
exercised.

Delivery is as over zenoh with one subscription per receiver: each link
(sender, receiver) is FIFO, and which link delivers next is drawn from a
seeded ``random.Random``, so the interleaving varies but is reproducible.
Time is virtual: it moves only when nothing is in flight, to the earliest
deadline of the core or wakeup of a node (gossip's activations); the core's
timeouts then fire only where a module really is silent. A killed module
(``kill``, or ``kill_at`` a step) receives nothing from then on and the
core gets its ``ModuleGone``; its theta is its last checkpoint's, as in a
zenoh run. Checkpoints (``checkpoint_every``) and the core's effects (rows,
states, events, log lines) are kept in memory; ``resume`` starts a stack
from them, as ``--resume`` does from files.

Impairment is the zenoh run's: the scenario's ``[faults]`` loss and
duplication act on every module-to-module message through a
``protocol.impairment.Impairment`` on the sender's own stream
(``impairment_stream(seed, run, i)``, four doubles per message, in the
order the node sends them), so the same messages are lost as a module
process would lose given the same sends. Delay and reordering hold messages
in real time and are refused here. ``agreed`` keeps, per (episode, module),
the reward an exchange core's result gave the learner: with the run's mean
reward it measures how far the exchange got.
"""

import random
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from coordinator.engine.local import RunResult
from coordinator.core.coordinator_core import CoordinatorConfig, CoordinatorCore
from coordinator.core.exchange_clock import ClockTiming
from coordinator.core.effects import (
    AskLauncher, Broadcast, Log, ModuleGone, Received, Record, Row, SaveState, Say, Send, Timer)
from coordinator.simulation.memory_bus import FOREVER, ready_links
from module_node.cores import make_core
from module_node.parameter_averaging import make_parameter_core
from module_node.learner import Learner
from module_node.lies import lie_of
from module_node.node import ModuleNode, Outgoing
from protocol import messages as m
from protocol.constants import VIRTUAL_GOSSIP_INTERVAL
from protocol.errors import ProtocolError
from protocol.experience import TABLE_SHAPE
from protocol.impairment import Impairment
from protocol.streams import gossip_stream, impairment_stream, module_stream

PID = 1
"""The process id every in-memory module says in its Hello."""


def untimed_config(scenario, condition: str, *, seed: int, run: int, run_id: str = "mem", **kw) -> CoordinatorConfig:
    """The coordinator's config of an in-memory run whose timeouts fire only where a module really is silent."""
    return CoordinatorConfig(run_id=run_id, scenario=scenario, condition=condition, seed=seed, run=run,
                             start_timeout=FOREVER, reply_timeout=FOREVER,
                             clock=ClockTiming(round_timeout=FOREVER, gossip_limit=FOREVER), **kw)


@dataclass(frozen=True, slots=True)
class Saved:
    """A module's checkpoint, in memory."""

    episodes_done: int
    """Episodes it had learned from."""
    theta: np.ndarray
    """Its theta then."""
    gossip: dict
    """Its gossip stream's state then."""
    impairment: dict | None = None
    """Its impairment stream's state then (None: the stream's start)."""


class MemoryStack:
    """The run of `cfg` (a CoordinatorConfig) in memory; `seed` draws the delivery order."""

    def __init__(self, cfg: CoordinatorConfig, *, seed: int = 0, gossip_interval: float = VIRTUAL_GOSSIP_INTERVAL, clock_first: bool = False,
                 saved: dict[int, Saved] | None = None, kill_at: tuple[int, int, int] | None = None):
        self.cfg = cfg
        self.clock_first = clock_first
        """The coordinator's links deliver first whenever they hold something (flood-id: every tick lands
        before the round's first flood, the order the engine's rounds assume)."""
        self.core = CoordinatorCore(cfg)
        self.n = self.core.n
        self.rng = random.Random(seed)
        self.now = 0.0
        self.kill_at = kill_at
        """(module, episode, step): the module dies as that step's ObserveAll goes out."""
        self.links: dict[tuple[int, int], deque[bytes]] = {}
        self.dead: set[int] = set()
        self.saved: dict[int, Saved] = dict(saved or {})
        self.rows: list[Row] = []
        self.states: list[dict] = []
        self.events: list[dict] = []
        self.rejected: dict[int, Counter] = {i: Counter() for i in range(self.n)}
        """What each node refused, by reason (a restarted one refuses the episode it joined in)."""
        self.lines: list[str] = []
        """What the core said (launcher lines) and logged, in order."""
        self.gossip = {}
        """Module -> its gossip stream (kept for its checkpoints)."""
        self.gossip_interval = gossip_interval
        f = cfg.scenario.faults
        if f.delay_ms or f.reorder:
            raise ValueError("the in-memory stack has no real time: faults.delay_ms and faults.reorder must be 0")
        self.impairment: dict[int, Impairment] = {}
        """Module -> the impairment on its sends to other modules (loss, duplication; empty without them)."""
        self.impairment_rng: dict[int, np.random.Generator] = {}
        """Module -> its impairment stream (kept for its checkpoints)."""
        self.agreed: dict[tuple[int, int], float] = {}
        """(episode, module) -> the reward its exchange core's result gave its learner."""
        self.nodes = {i: self._node(i) for i in range(self.n)}
        self._gone: ModuleGone | None = None  # a kill_at death, told to the core after the broadcast
        self._started = False

    def _node(self, i: int) -> ModuleNode:
        c = self.cfg
        start = self.saved.get(i)
        gossip = gossip_stream(c.seed, c.run, i)
        if start is not None:
            gossip.bit_generator.state = start.gossip
        core = make_core(c.condition, i, c.scenario.agreement, gossip_rng=gossip, gossip_interval=self.gossip_interval,
                         steps=c.scenario.episode.steps)
        learner = Learner(module_stream(c.seed, c.run, i), None if start is None else start.theta)
        self.gossip[i] = gossip
        f = c.scenario.faults
        if f.loss or f.duplicate:
            rng = impairment_stream(c.seed, c.run, i)
            if start is not None and start.impairment is not None:
                rng.bit_generator.state = start.impairment
            self.impairment[i] = Impairment(rng, f.loss, f.duplicate)
            self.impairment_rng[i] = rng
        return ModuleNode(i, c.condition, learner, core,
                          parameter_core=make_parameter_core(c.condition, i, c.scenario.agreement),
                          episodes_done=0 if start is None else start.episodes_done,
                          lie=lie_of(c.scenario.faults, i, c.seed, c.run, c.scenario.episode.steps))

    @classmethod
    def resume(cls, cfg: CoordinatorConfig, before: "MemoryStack", **kw) -> "MemoryStack":
        """A new stack continuing `before`'s run from its latest coordinator checkpoint and the modules' ones."""
        state = before.states[-1]
        p = state["episodes_done"]
        saved = {i: before.saved_at(i, p) for i in range(before.n)}
        stack = cls(cfg, saved={i: s for i, s in saved.items() if s is not None}, **kw)
        events = [ev for ev in before.events if CoordinatorCore.kept_event(p)(ev)]
        rows = [[str(cfg.run), str(r.episode), repr(r.alpha), repr(r.beta), repr(r.dx), str(r.moves), str(r.rounds)]
                for r in before.rows[:p]]
        stack._apply(stack.core.resume(state, rows, events))
        return stack

    def saved_at(self, i: int, episodes_done: int) -> Saved | None:
        s = self.saved.get(i)
        return s if s is not None and s.episodes_done == episodes_done else None

    # -- driving ----------------------------------------------------------------------------
    def run(self, limit: int = 50_000_000) -> RunResult:
        """Play the run to its end; its result."""
        self.run_until(lambda: self.core.done, limit)
        return self.result()

    def run_until(self, stop, limit: int = 50_000_000) -> None:
        """Deliver and move time until stop() holds."""
        if not self._started:
            self._started = True
            self._apply(self.core.start(self.now))
            for i in range(self.n):
                self._from_node(i, [self.nodes[i].hello(PID)])
        for _ in range(limit):
            if stop():
                return
            busy = ready_links(self.links, self.clock_first)
            if busy:
                self._deliver(*busy[self.rng.randrange(len(busy))])
            else:
                self._advance()
        raise RuntimeError(f"no end after {limit} deliveries")

    def kill(self, i: int) -> None:
        """Module i dies: it gets nothing more, and the coordinator sees its liveliness go."""
        self.dead.add(i)
        self._apply(self.core.handle(ModuleGone(i), self.now))

    def restart(self, i: int) -> None:
        """Killed module i comes back as a new node from its last checkpoint and says Hello."""
        self.dead.discard(i)
        self.nodes[i] = self._node(i)
        self._from_node(i, [self.nodes[i].hello(PID)])

    def result(self) -> RunResult:
        """The run's result (a killed module's theta: its last checkpoint's, zero if none)."""
        thetas = []
        for i in range(self.n):
            if i in self.dead:
                s = self.saved.get(i)
                thetas.append(np.zeros(TABLE_SHAPE) if s is None else s.theta)
            else:
                thetas.append(self.nodes[i].learner.theta)
        return self.core.result(thetas)

    # -- moving messages -------------------------------------------------------------------
    def _put(self, src: int, dst: int, msg: m.Message) -> None:
        if dst not in self.dead:
            self.links.setdefault((src, dst), deque()).append(m.encode(msg))

    def _apply(self, effects) -> None:
        for effect in effects:
            if isinstance(effect, Send):
                self._put(m.COORDINATOR_ID, effect.module, effect.message)
            elif isinstance(effect, Broadcast):
                msg = effect.message
                if self.kill_at is not None and isinstance(msg, m.ObserveAll) and \
                        (msg.episode, msg.step) == self.kill_at[1:] and self.kill_at[0] not in self.dead:
                    self.kill_at, victim = None, self.kill_at[0]
                    self.dead.add(victim)
                    self._gone = ModuleGone(victim)
                for i in range(self.n):
                    self._put(m.COORDINATOR_ID, i, msg)
            elif isinstance(effect, Row):
                self.rows.append(effect)
            elif isinstance(effect, SaveState):
                self.states.append(effect.state)
            elif isinstance(effect, Record):
                self.events.append(effect.event)
            elif isinstance(effect, Say | Log):
                self.lines.append(effect.line if isinstance(effect, Say) else effect.text)
            elif isinstance(effect, AskLauncher):
                raise RuntimeError("the in-memory stack has no launcher")
        if self._gone is not None:
            gone, self._gone = self._gone, None
            self._apply(self.core.handle(gone, self.now))

    def _deliver(self, src: int, dst: int) -> None:
        msg = m.decode(self.links[(src, dst)].popleft())
        if dst in self.dead:
            return  # in flight when it died
        if dst == m.COORDINATOR_ID:
            self._apply(self.core.handle(Received(msg), self.now))
            return
        node = self.nodes[dst]
        try:
            out = node.handle(msg, self.now)
        except ProtocolError as exc:  # counted and dropped, as the module process does
            self.rejected[dst][exc.reason] += 1
            return
        if node.stopped is not None:
            # What the module process does on Shutdown: its theta is kept, then it says Bye.
            out = [*out, Outgoing(m.COORDINATOR_ID, m.Bye(module=dst, reason=node.stopped))]
        self._from_node(dst, out)

    def _from_node(self, i: int, outgoing) -> None:
        node = self.nodes[i]
        k = self.cfg.checkpoint_every
        if k and node.episodes_done % k == 0 and node.episodes_done > 0 and self.saved_at(i, node.episodes_done) is None:
            # Saved before UpdateDone goes out, as the module process does.
            rng = self.impairment_rng.get(i)
            self.saved[i] = Saved(node.episodes_done, node.learner.theta.copy(), self.gossip[i].bit_generator.state,
                                  None if rng is None else rng.bit_generator.state)
        core, e = node.core, node.episodes_done - 1
        if core is not None and core.done and core.episode == e and (e, i) not in self.agreed:
            self.agreed[(e, i)] = core.result()[0]
        if node.wants_hello:
            node.wants_hello = False
            outgoing = [*outgoing, node.hello(PID)]
        impaired = self.impairment.get(i)
        for out in outgoing:
            if impaired is None or out.to == m.COORDINATOR_ID:
                self._put(i, out.to, out.message)
                continue
            impaired.send(out, self.now)  # no delay: what survives is due at once (twice, if duplicated)
            for kept in impaired.due(self.now):
                self._put(i, kept.to, kept.message)

    def _advance(self) -> None:
        """Nothing in flight: move time to the next deadline or wakeup and act on it."""
        due = [n.wakeup for i, n in self.nodes.items() if i not in self.dead and n.wakeup is not None]
        if self.core.deadline is not None:
            due.append(self.core.deadline)
        if not due:
            raise RuntimeError("stuck: nothing in flight and no deadline")
        self.now = max(self.now, min(due))
        for i in sorted(self.nodes):
            node = self.nodes[i]
            if i not in self.dead and node.wakeup is not None and node.wakeup <= self.now:
                self._from_node(i, node.poll(self.now))
        if self.core.deadline is not None and self.core.deadline <= self.now and not any(self.links.values()):
            self._apply(self.core.handle(Timer(), self.now))
