"""An in-memory network for exchange cores and the coordinator's clock (no sockets).

Core objects: ``Bus`` (links, virtual time, delivery), ``BUS_TIMING`` (the
clock's timing there) and ``FOREVER``, ``ready_links`` (which
links may deliver next, shared with ``memory_stack``), ``faces`` (every
module's N, E, S, W neighbours on a ``Lattice``) and ``exchange`` (one
end-of-episode exchange: start every core and the clock, run to the end,
collect the results). It is the in-memory transport the design asks for
beside zenoh, for deterministic tests: the agreement tests drive the cores
over it, and ``dgaps bandwidth`` (``coordinator.analysis.bandwidth``) counts
the bytes it carries.

Every message is encoded to bytes when sent and decoded when delivered
(``protocol.messages``), so the wire form is exercised; ``wire=False``
passes the message objects instead (counters still travel as the cores'
rle bytes; only the msgpack envelope and its validation are skipped, which
is most of the cost of a long run). Each link (source, destination) is
FIFO; which link delivers next is drawn from a seeded
``random.Random``, so the interleaving varies but is reproducible. With
``clock_first`` the coordinator's links go first whenever they hold
something (every tick lands before the round's first share). Time is
virtual: it moves only when nothing is in flight, to the earliest core
wakeup or clock deadline; due cores are polled in id order, and what each
sends is delivered before the next is polled. ``drop(src, dst, msg)`` and
``duplicate(src, dst, msg)`` impair links.
"""

import random
from collections import Counter, deque
from collections.abc import Callable, Mapping

import numpy as np

from coordinator.core.exchange_clock import ClockTiming, ExchangeClock
from coordinator.physics.lattice import Lattice
from module_node.exchange import ExchangeCore, Outbox
from protocol.messages import COORDINATOR_ID
from protocol import messages as m

Impair = Callable[[int, int, m.Message], bool]

FOREVER = 1e12
"""Virtual seconds: a timeout this long never fires where every module answers (time moves only when nothing is
in flight)."""
BUS_TIMING = ClockTiming(gossip_limit=FOREVER)
"""The clock's timing on the bus: gossip ends by its reports, never by its limit; a lost share still closes its
round at the round timeout."""


class Bus:
    """Deterministic delivery between cores (ids) and the clock (COORDINATOR_ID)."""

    def __init__(self, seed: int = 0, *, clock_first: bool = False, drop: Impair | None = None,
                 duplicate: Impair | None = None, wire: bool = True):
        self.rng = random.Random(seed)
        self.wire = wire
        self.clock_first = clock_first
        self.drop = drop
        self.duplicate = duplicate
        self.now = 0.0
        self.links: dict[tuple[int, int], deque] = {}
        self.sent: Counter[str] = Counter()
        """Messages put on a link, by kind."""
        self.bytes = 0
        """Encoded bytes put on links (wire=True)."""
        self.dropped = 0
        self.delivered = 0

    def send(self, src: int, outbox: Outbox) -> None:
        for dst, msg in outbox:
            data = m.encode(msg) if self.wire else msg
            if self.drop is not None and self.drop(src, dst, msg):
                self.dropped += 1
                continue
            copies = 2 if self.duplicate is not None and self.duplicate(src, dst, msg) else 1
            for _ in range(copies):
                self.links.setdefault((src, dst), deque()).append(data)
                self.sent[msg.kind] += 1
                self.bytes += len(data) if self.wire else 0

    def in_flight(self) -> bool:
        return any(self.links.values())

    def deliver_one(self, cores: Mapping[int, ExchangeCore], clock: ExchangeClock | None) -> None:
        busy = ready_links(self.links, self.clock_first)
        src, dst = busy[self.rng.randrange(len(busy))]
        data = self.links[(src, dst)].popleft()
        msg = m.decode(data) if self.wire else data
        self.delivered += 1
        if dst == COORDINATOR_ID:
            if clock is not None:
                self.send(COORDINATOR_ID, clock.handle(msg, self.now))
        elif dst in cores:
            core = cores[dst]
            out = core.tick(msg, self.now) if isinstance(msg, m.RoundTick) else core.handle(msg, self.now)
            self.send(dst, out)

    def drain(self, cores: Mapping[int, ExchangeCore], clock: ExchangeClock | None) -> None:
        while self.in_flight():
            self.deliver_one(cores, clock)

    def run(self, cores: Mapping[int, ExchangeCore], clock: ExchangeClock | None, limit: int = 10_000_000) -> None:
        """Deliver, and move time, until the clock is done (or absent) and nothing is in flight."""
        for _ in range(limit):
            self.drain(cores, clock)
            if clock is None or clock.done:
                if not any(c.wakeup is not None for c in cores.values()):
                    return
            due = [c.wakeup for c in cores.values() if c.wakeup is not None]
            if clock is not None and clock.deadline is not None:
                due.append(clock.deadline)
            if not due:
                raise RuntimeError("stuck: nothing in flight, no timer, and the clock is not done")
            self.now = max(self.now, min(due))
            for i in sorted(cores):
                wake = cores[i].wakeup
                if wake is not None and wake <= self.now:
                    self.send(i, cores[i].poll(self.now))
                    self.drain(cores, clock)
            if clock is not None and clock.deadline is not None and clock.deadline <= self.now:
                self.send(COORDINATOR_ID, clock.poll(self.now))
        raise RuntimeError(f"no end after {limit} bus steps")


def ready_links(links: Mapping[tuple[int, int], deque], clock_first: bool) -> list[tuple[int, int]]:
    """The (source, destination) links holding a message, sorted; with clock_first only the coordinator's, if any."""
    busy = sorted(k for k, q in links.items() if q)
    if clock_first and any(src == COORDINATOR_ID for src, _ in busy):
        busy = [k for k in busy if k[0] == COORDINATOR_ID]
    return busy


def faces(lattice: Lattice, live=None) -> list[tuple[int | None, ...]]:
    """Every module's live face neighbours, N, E, S, W (None: free, ground or dead)."""
    pos = [tuple(int(v) for v in p) for p in lattice.positions]
    at = {p: i for i, p in enumerate(pos)}
    alive = [True] * len(pos) if live is None else [bool(v) for v in live]
    out = []
    for i, (x, y) in enumerate(pos):
        row = []
        for dx, dy in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            j = at.get((x + dx, y + dy))
            row.append(j if j is not None and alive[j] and alive[i] else None)
        out.append(tuple(row))
    return out


def exchange(bus: Bus, cores: Mapping[int, ExchangeCore], clock: ExchangeClock | None, episode: int,
             lattice: Lattice, rewards, counts, live=None) -> dict[int, tuple[float, np.ndarray]]:
    """One end-of-episode exchange at the lattice's configuration; {id: (reward, counts)} of the live cores."""
    alive = [True] * lattice.n if live is None else [bool(v) for v in live]
    f = faces(lattice, alive)
    pos = lattice.positions
    bus.now = 0.0
    ids = [i for i in sorted(cores) if alive[i]]
    for i in ids:
        bus.send(i, cores[i].start(episode, float(rewards[i]), counts[i], f[i], pos[i], bus.now))
    if clock is not None:
        bus.send(COORDINATOR_ID, clock.start(episode, ids, bus.now))
    bus.run({i: cores[i] for i in ids}, clock)
    return {i: cores[i].result() for i in ids}
