"""The module process: one robot module as one OS process on zenoh.

Core objects: ``load_module`` (the ``Module``: its node, streams and
counters, from scratch or from its checkpoint), ``ModuleProcess`` (the
process's life in parts a test can drive: join, say Hello, serve, save
theta, say Bye), ``run_module`` (both over a zenoh session) and ``main``
(``python -m module_node ...``); what the process is told is
``module_node.config``'s ``ModuleConfig``.

The process owns one zenoh session (``protocol.transport_zenoh``): it
subscribes to its own keys and the broadcast (``Keys.module_subscription``),
declares its liveliness token and watches the coordinator's; every message
travels sealed (``protocol.envelope``, the run key from ``DGAPS_RUN_KEY``),
and its exchange messages to neighbours go through the injected impairment
of the run, if any (the settings' ``impairment``; stream
``impairment_stream(seed, run, i)``). Decisions and
exchanges are ``module_node.node.ModuleNode``'s; this file only moves bytes,
counts and logs rejected messages (by reason) and writes checkpoints
(``module_node.checkpoint``): when the episodes done reach a multiple of
``checkpoint_every`` (the coordinator checkpoints at the same episodes),
before it reports the episode's ``UpdateDone``, and at the end. ``--from-checkpoint``
starts it from a checkpoint (``latest``: a module restarted after a kill;
a number: a run resumed after its coordinator died). SIGCONT (a hung module
continued) makes it say Hello again, to rejoin (docs/explanation/faults.md); after a
stop of half zenoh's lease or more, when ``module_node.rejoin`` says (once
the coordinator's liveliness token went and came back, or the links held).
On its way out it writes its
transport's wire counts (``protocol.wire_count``).

Exit status: 0 after a Shutdown (theta saved); 1 when the coordinator went
away (its token gone for ``return_timeout`` seconds) or went silent for ``idle_timeout`` seconds, the launcher went away
(``module_node.parent``: looked at every second), or the start failed (no
answer ``start_timeout`` seconds after the process started).
"""

import argparse
import logging
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocol.streams import gossip_stream, impairment_stream, module_stream
from module_node import checkpoint
from module_node.agreement_math import partner_face
from module_node.checkpoint import Checkpoint
from module_node.config import LATEST, ModuleConfig, add_arguments, config_from_args
from module_node.cores import make_core
from module_node.parameter_averaging import make_parameter_core
from module_node.learner import Learner, warm_kernels
from module_node.node import ModuleNode, Outgoing
from module_node.parent import CHECK_EVERY, LauncherWatch
from module_node.rejoin import ASK, GIVE_UP, HELLO, SETTLE, Rejoin
from protocol.messages import COORDINATOR_ID
from protocol import experience, jit
from protocol import messages as m
from protocol.constants import LOGGED_REJECTS
from protocol.envelope import Seal, run_key
from protocol.identity import identity_from
from protocol.errors import ProtocolError
from protocol.impairment import Impairment
from protocol.keys import Keys
from protocol.transport_zenoh import Inbound, MessageTransport, Presence, Wakeup
from protocol.wire_count import spool_file, wire_file
from scenarios.conditions import CONDITIONS

log = logging.getLogger("dgaps.module")

ASK_TIMEOUT = 0.5
"""Seconds one question whether the coordinator's token is back may take (``module_node.rejoin``)."""
DRAIN = 32
"""Queued events one turn takes at most before it looks at its timers again."""


class ModuleFailed(Exception):
    """The module process cannot go on (no coordinator, silence, start failure)."""


def _starting_point(cfg: ModuleConfig) -> Checkpoint | None:
    if cfg.from_checkpoint is None:
        return None
    episodes = None if cfg.from_checkpoint == LATEST else cfg.from_checkpoint
    ckpt = checkpoint.load(cfg.run_dir, cfg.module, episodes)
    if ckpt is None and episodes is not None:
        raise ModuleFailed(f"no checkpoint of module {cfg.module} covering {episodes} episodes in {cfg.run_dir}")
    if episodes is not None:
        # A resume from these episodes: generations after them belong to a future that will be played again.
        checkpoint.forget_after(cfg.run_dir, cfg.module, episodes)
    if ckpt is None:
        log.warning("no checkpoint to restart from: starting from scratch")
    return ckpt


def _reason(exc: ProtocolError, default: str) -> str:
    return exc.reason or default


def warm_caches() -> None:
    """Compile (or load from numba's cache) every kernel a module uses.

    The launcher calls it once before starting N children, so that on a cold
    cache they load one compile instead of racing N compiles on the same
    cores (which can outlast the coordinator's reply timeout).
    """
    warm_kernels()
    experience.warm_kernels()
    partner_face(0, 0, 0)


@dataclass
class Module:
    """What a module process holds apart from its transport: the node, its streams and what its checkpoint said."""

    node: ModuleNode
    """The sans-IO node (its learner and exchange core inside)."""
    gossip_rng: np.random.Generator
    """Its gossip stream (its state goes into every checkpoint)."""
    impairment_rng: np.random.Generator
    """Its impairment stream (likewise)."""
    impairment: Impairment
    """The injected impairment of its exchange messages, on that stream."""
    counted: dict
    """The counters of the checkpoint it started from (empty from scratch)."""
    origin: dict
    """Where it started: the episodes and theta hash of that checkpoint (empty from scratch)."""


def load_module(cfg: ModuleConfig) -> Module:
    """The module of ``cfg``: from scratch or from its checkpoint, streams and counters restored; ModuleFailed if
    the checkpoint asked for is not there."""
    s = cfg.settings
    start = _starting_point(cfg)
    gossip_rng = gossip_stream(s.seed, s.run, cfg.module)
    impair_rng = impairment_stream(s.seed, s.run, cfg.module)
    if start is not None:
        if "gossip" in start.streams:
            gossip_rng.bit_generator.state = start.streams["gossip"]
        if "impairment" in start.streams:
            impair_rng.bit_generator.state = start.streams["impairment"]
        log.info("starting from the checkpoint of %d episodes (theta sha256 %s)", start.episodes_done, start.sha256)
    f = s.impairment
    impairment = Impairment(impair_rng, f.loss, f.duplicate, f.delay_ms, f.reorder)
    counted = start.counters if start is not None else {}
    if impairment.active and "impairment" in counted:
        impairment.dropped, impairment.duplicated, impairment.reordered = (
            counted["impairment"][k] for k in ("dropped", "duplicated", "reordered"))
    core = make_core(s.condition, cfg.module, s.agreement, gossip_rng=gossip_rng, gossip_interval=s.gossip_interval,
                     steps=s.steps)
    learner = Learner(module_stream(s.seed, s.run, cfg.module), None if start is None else start.theta)
    node = ModuleNode(cfg.module, s.condition, learner, core,
                      parameter_core=make_parameter_core(s.condition, cfg.module, s.agreement),
                      episodes_done=0 if start is None else start.episodes_done, lie=s.lie_for(cfg.module))
    node.learned = [list(r) for r in counted.get("learned", [])]  # what its checkpoint's theta has learned from
    # Where it started: the theta the learner holds, hashed as a checkpoint file would be (equal to the file's iff equal).
    origin = {} if start is None else {"episodes_done": start.episodes_done, "sha256": checkpoint.sha256_of(learner.theta)}
    return Module(node, gossip_rng, impair_rng, impairment, counted, origin)


class ModuleProcess:
    """The life of one module process over its transport, in parts a test can drive.

    ``run`` is the whole life: ``join`` (wait for a route to the coordinator,
    say Hello), ``turn`` until the node is stopped (one wait for the next
    event and what follows it: ``take``), then ``finish`` (theta saved, Bye)
    or, on ``ModuleFailed``, ``fail``; ``close`` at the end either way.
    ``transport`` is a ``MessageTransport`` or anything with its methods;
    ``clock`` and ``launcher`` (a ``LauncherWatch``) can be a test's.
    """

    def __init__(self, cfg: ModuleConfig, module: Module, transport: MessageTransport, *, started: float,
                 launcher: LauncherWatch, clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self.settings = cfg.settings
        self.module = module
        self.node = module.node
        self.transport = transport
        self.keys = Keys(cfg.run_id)
        self.started = started
        """When the process started: the start timeout counts from here, whatever the start-up waited for."""
        self.launcher = launcher
        self.clock = clock
        self.rejected: Counter[str] = Counter(module.counted.get("rejected", {}))
        """Messages this process refused, by reason (those of the checkpoint it started from included)."""
        self.saved_at = self.node.episodes_done
        """Episodes done at the last checkpoint written."""
        self.next_hello = 0.0
        """Not registered yet: when the next Hello is due."""
        self.last_heard = started
        """When the coordinator was last heard from (or the process last ran)."""
        self.after = started
        """When the last wait for an event returned (a long gap to the next: the process did not run)."""
        self._inbox = self.keys.coordinator_inbox  # a Keys property formats its key at every read
        self._exchange_keys: dict[tuple[int, ...], str] = {}
        """The exchange key of each group of neighbours sent to (a module has a few)."""
        self.rejoin = Rejoin(max(transport.lease / 2, CHECK_EVERY + 0.5), self.settings.return_timeout)
        transport.wire.spool_to(spool_file(cfg.run_dir, cfg.module))  # past episodes' counts out of memory

    # -- the whole life ---------------------------------------------------------------
    def run(self) -> int:
        """The process's life; its exit status."""
        # A hung module that is continued asks to rejoin; MessageTransport.post is safe in a handler.
        signal.signal(signal.SIGCONT, lambda signum, frame: self.transport.post("continued"))
        try:
            self.join()
            while self.node.stopped is None:
                self.turn(self.clock())
            return self.finish()
        except ModuleFailed as exc:
            return self.fail(exc)
        finally:
            self.close()

    def join(self) -> None:
        """Wait for a route to the coordinator (ModuleFailed past the start timeout), then say Hello."""
        while not self.transport.wait_matching(self.keys.coordinator_inbox, min(CHECK_EVERY, self.settings.start_timeout)):
            self.check_alive(self.clock())
        self.hello()
        self.next_hello = self.clock() + self.settings.hello_interval
        self.last_heard = self.after = self.clock()

    def turn(self, now: float) -> None:
        """One pass: the checks and timers due at ``now``, one wait for an event, and what it brings."""
        self.check_alive(now)
        if self.node.wakeup is not None and self.node.wakeup <= now:
            self.send(self.node.poll(now))  # gossip's own activations
        self.follow_rejoin(now)
        wait = self.hello_or_idle(now)
        event = self.transport.recv(min(wait, self.rejoin.wait(now), CHECK_EVERY))
        self.after, ran_at = self.clock(), self.after
        if self.rejoin.ran(self.after - ran_at, self.after):
            log.info("%.1f s without running (lease %g s): saying Hello once the links are settled",
                     self.after - ran_at, self.transport.lease)
        taken = 0
        while event is not None:
            self.take(event)
            taken += 1
            # What is already queued is taken without the checks above (they look at seconds, a message takes
            # microseconds); a core with its own timer (gossip) gets its turn between messages.
            if taken == DRAIN or self.node.stopped is not None or self.node.wakeup is not None:
                break
            event = self.transport.recv(0.0)

    def finish(self) -> int:
        """After a Shutdown: theta saved (synced), Bye said; 0."""
        self.save(sync=True)
        bye = m.Bye(module=self.cfg.module, reason=f"theta saved after {self.node.episodes_done} episodes")
        self.transport.send(self.keys.coordinator_inbox, bye)
        every = self.counters()["rejected"]
        if every:
            log.warning("rejected %d message(s) in all: %s", sum(every.values()), every)
        return 0

    def fail(self, exc: ModuleFailed) -> int:
        """The process cannot go on: a new checkpoint if it learned since the last; 1."""
        log.error("%s; stopping (theta after %d episodes kept)", exc, self.node.episodes_done)
        if self.node.episodes_done > self.saved_at:
            # A new generation only: the one of the last completed episode must stay for a resume.
            self.save()
        return 1

    def close(self) -> None:
        """Close the transport and write its wire counts."""
        self.transport.close()
        cfg = self.cfg
        self.transport.wire.write(wire_file(cfg.run_dir, cfg.module), process=f"module-{cfg.module}", module=cfg.module)

    # -- the parts of a turn -----------------------------------------------------------
    def check_alive(self, now: float) -> None:
        """ModuleFailed if the launcher is gone, or the coordinator never answered within the start timeout."""
        if self.launcher.gone():
            raise ModuleFailed("the launcher went away")
        if not self.node.registered and now - self.started > self.settings.start_timeout:
            raise ModuleFailed(f"no answer from the coordinator in {self.settings.start_timeout:g} s")

    def follow_rejoin(self, now: float) -> None:
        """Do what the rejoin's rules say is due: give up, ask whether the coordinator's token is back, Hello."""
        due = self.rejoin.due(now)
        if due == GIVE_UP:
            raise ModuleFailed(f"the coordinator went away (its token did not come back in "
                               f"{self.settings.return_timeout:g} s)")
        if due == ASK:
            if self.transport.alive(self.keys.coordinator_token, ASK_TIMEOUT):
                self.token_back("found by asking")
            elif self.rejoin.not_found(now):
                # Seen here about once in 15 hangs past the lease: zenoh links again but the token never
                # returns to this session. A new session's watch finds it (its history) if it is there.
                log.warning("the coordinator's token is still gone after %.1f s: opening a new zenoh session",
                            now - self.rejoin.gone_at)
                self.transport.reopen()
        elif due == HELLO:
            log.info("the coordinator's token stayed through the stop: saying Hello to rejoin")
            self.hello()

    def hello_or_idle(self, now: float) -> float:
        """Not registered: a Hello when due; registered: ModuleFailed after idle_timeout of silence.
        How long the wait for the next event may be."""
        s = self.settings
        if not self.node.registered:
            if now >= self.next_hello:
                self.hello()
                self.next_hello = now + s.hello_interval
            return max(0.0, self.next_hello - now)
        if now - self.last_heard > s.idle_timeout:
            raise ModuleFailed(f"nothing from the coordinator for {s.idle_timeout:g} s")
        wait = s.idle_timeout - (now - self.last_heard)
        if self.node.wakeup is not None:
            wait = min(wait, max(0.0, self.node.wakeup - now))
        return wait

    def take(self, event: Inbound | Presence | Wakeup) -> None:
        """One event from the transport."""
        if isinstance(event, Inbound):
            self.deliver(event)
        elif isinstance(event, Presence):
            self.presence(event)
        else:
            self.woken()

    def woken(self) -> None:
        """The transport's own wakeup (SIGCONT: the process was stopped and continued)."""
        self.last_heard = self.after  # the time stopped is not the coordinator's silence
        if self.rejoin.quiet:
            log.info("continued after a stop: saying Hello to rejoin")
            self.hello()

    def presence(self, event: Presence) -> None:
        """A liveliness token came or went; only the coordinator's matters."""
        if event.key != self.keys.coordinator_token:
            return
        if not event.alive:
            # Also what a module stopped for longer than zenoh's lease sees once continued: its peers
            # closed its links. Zenoh links again to the endpoints it connects to by itself, and the
            # token comes back; a coordinator that is really gone does not (then: return_timeout).
            # (A reopened session's old watch says it once more: not a new wait.)
            if self.rejoin.token_gone(self.clock()):
                log.warning("the coordinator's token went away: waiting up to %g s for it",
                            self.settings.return_timeout)
        elif self.rejoin.gone_at is not None:
            self.token_back("seen")

    def deliver(self, event: Inbound) -> None:
        """A message (its transport checked it): to the node, what it answers sent (a checkpoint first when one is due)."""
        self.last_heard = self.clock()
        try:
            outgoing = self.node.handle(event.message, self.last_heard)
        except ProtocolError as exc:
            self.refuse(_reason(exc, "unexpected"), event.key, exc)
            return
        if self.node.wants_hello:
            self.node.wants_hello = False
            if self.rejoin.quiet:
                outgoing = [*outgoing, self.hello_message()]
        every = self.settings.checkpoint_every
        done = self.node.episodes_done
        if every and done > self.saved_at and done % every == 0:
            # Saved before UpdateDone goes out: an episode the coordinator counts complete is on disk.
            self.save()
        self.send(outgoing)

    def token_back(self, how: str) -> None:
        """The coordinator's token is back (how: seen by the watch, or found by asking): Hello to rejoin."""
        log.info("the coordinator's token is back after %.1f s (%s): saying Hello to rejoin",
                 self.clock() - self.rejoin.gone_at, how)
        self.rejoin.token_back()
        self.transport.wait_matching(self.keys.coordinator_inbox, SETTLE)  # a route to the coordinator, not only its token
        self.last_heard = self.clock()
        self.hello()

    # -- sending, refusing, saving ------------------------------------------------------
    def hello_message(self) -> Outgoing:
        return self.node.hello(os.getpid())

    def hello(self) -> None:
        self.send([self.hello_message()])

    def send(self, outgoing: list[Outgoing]) -> None:
        """Put the node's messages on the wire.

        A core sends one message object to several neighbours (in a row): one
        put on the key that names them all; one put per neighbour when the
        run impairs the links, each link losing on its own."""
        t, keys = self.transport, self.keys
        k = 0
        while k < len(outgoing):
            msg, to = outgoing[k].message, [outgoing[k].to]
            k += 1
            if to[0] == COORDINATOR_ID:
                t.send(self._inbox, msg)
                continue
            while k < len(outgoing) and outgoing[k].message is msg and outgoing[k].to != COORDINATOR_ID:
                to.append(outgoing[k].to)
                k += 1
            for group in ((j,) for j in to) if t.impairment is not None else [tuple(to)]:
                key = self._exchange_keys.get(group)
                if key is None:
                    key = self._exchange_keys[group] = keys.module_exchange(*group)
                t.send(key, msg, impaired=True)

    def refuse(self, reason: str, key: str, exc: Exception) -> None:
        """Count a message refused; log the first LOGGED_REJECTS."""
        self.rejected[reason] += 1
        total = sum(self.rejected.values())
        if total <= LOGGED_REJECTS:
            log.warning("rejected a message on %s: %s: %s (%d so far)", key, reason, exc, total)

    def counters(self) -> dict:
        """What a checkpoint keeps besides theta: rejections by reason, episodes learned, the impairment's counts."""
        core = self.node.core
        every = self.rejected + self.transport.rejected + (core.rejected if core is not None else Counter())
        out = {"rejected": dict(sorted(every.items())), "learned": self.node.learned}
        im = self.transport.impairment
        if im is not None:
            out["impairment"] = {"dropped": im.dropped, "duplicated": im.duplicated, "reordered": im.reordered}
        return out

    def save(self, sync: bool = False) -> None:
        """A checkpoint of theta, the streams and the counters (synced: the last, at the end)."""
        mod = self.module
        streams = {"gossip": mod.gossip_rng.bit_generator.state, "impairment": mod.impairment_rng.bit_generator.state}
        ckpt = Checkpoint(self.node.learner.theta, self.node.episodes_done, streams, self.counters(), mod.origin)
        checkpoint.save(self.cfg.run_dir, self.cfg.module, ckpt, sync)
        self.saved_at = self.node.episodes_done


def run_module(cfg: ModuleConfig) -> int:
    """The module process's life; returns its exit status."""
    started = time.monotonic()  # the start timeout counts from here, whatever the start-up waits for
    launcher = LauncherWatch()
    key, authenticated = run_key(cfg.run_id)
    if not authenticated:
        log.warning("DGAPS_RUN_KEY is not set: messages are checked for the run id but not authenticated")
    if CONDITIONS[cfg.settings.condition].counters_travel or not jit.deferred():
        warm_caches()  # counters travel: the codec now (numba, from its cache), not at the first payload
    try:
        module = load_module(cfg)
        identity = identity_from(cfg.identity, cfg.module)
    except ModuleFailed as exc:
        log.error("%s", exc)
        return 1
    except ValueError as exc:
        log.error("--identity: %s", exc)
        return 1
    keys = Keys(cfg.run_id)
    transport = MessageTransport(cfg.zenoh, keys.module_subscription(cfg.module),
                                 seal=Seal(cfg.run_id, key, sender=cfg.module, identity=identity),
                                 watch=keys.coordinator_token, token=keys.module_token(cfg.module),
                                 impairment=module.impairment)
    return ModuleProcess(cfg, module, transport, started=started, launcher=launcher).run()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m module_node", description="One robot module of a dgaps run over zenoh.")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        p.error(str(exc))
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s module {cfg.module}: %(message)s")
    try:
        return run_module(cfg)
    except ConnectionError as exc:
        log.error("%s", exc)
        return 1
    except KeyboardInterrupt:
        return 130
