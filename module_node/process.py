"""The module process: one robot module as one OS process on zenoh.

Core objects: ``run_module`` (the process's life: join, say Hello, serve,
save theta, say Bye) and ``main`` (``python -m module_node ...``); what the
process is told is ``module_node.config``'s ``ModuleConfig``.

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

from protocol.streams import gossip_stream, impairment_stream, module_stream
from module_node import checkpoint
from module_node.checkpoint import Checkpoint
from module_node.config import LATEST, ModuleConfig, add_arguments, config_from_args
from module_node.agreement_math import partner_face
from module_node.cores import make_core
from module_node.learner import Learner, warm_kernels
from module_node.node import ModuleNode
from module_node.parent import CHECK_EVERY, LauncherWatch
from module_node.rejoin import ASK, GIVE_UP, HELLO, SETTLE, Rejoin
from protocol.messages import COORDINATOR_ID
from protocol import experience, jit
from protocol import messages as m
from protocol.constants import LOGGED_REJECTS
from protocol.envelope import Seal, run_key
from protocol.errors import ProtocolError
from protocol.impairment import Impairment
from protocol.keys import Keys
from protocol.transport_zenoh import Delivery, Presence, Wakeup, ZenohTransport
from protocol.wire_count import wire_file
from scenarios.conditions import CONDITIONS

log = logging.getLogger("dgaps.module")

ASK_TIMEOUT = 0.5
"""Seconds one question whether the coordinator's token is back may take (``module_node.rejoin``)."""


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
    return getattr(exc, "reason", default)


def warm_caches() -> None:
    """Compile (or load from numba's cache) every kernel a module uses.

    The launcher calls it once before starting N children, so that on a cold
    cache they load one compile instead of racing N compiles on the same
    cores (which can outlast the coordinator's reply timeout).
    """
    warm_kernels()
    experience.warm_kernels()
    partner_face(0, 0, 0)


def run_module(cfg: ModuleConfig) -> int:
    """The module process's life; returns its exit status."""
    started = time.monotonic()  # the start timeout counts from here, whatever the start-up waits for
    launcher = LauncherWatch()
    keys = Keys(cfg.run_id)
    key, authenticated = run_key(cfg.run_id)
    if not authenticated:
        log.warning("DGAPS_RUN_KEY is not set: messages are checked for the run id but not authenticated")
    if CONDITIONS[cfg.settings.condition].counters_travel or not jit.deferred():
        warm_caches()  # counters travel: the codec now (numba, from its cache), not at the first payload
    try:
        start = _starting_point(cfg)
    except ModuleFailed as exc:
        log.error("%s", exc)
        return 1
    gossip_rng = gossip_stream(cfg.settings.seed, cfg.settings.run, cfg.module)
    impair_rng = impairment_stream(cfg.settings.seed, cfg.settings.run, cfg.module)
    if start is not None:
        if "gossip" in start.streams:
            gossip_rng.bit_generator.state = start.streams["gossip"]
        if "impairment" in start.streams:
            impair_rng.bit_generator.state = start.streams["impairment"]
        log.info("starting from the checkpoint of %d episodes (theta sha256 %s)", start.episodes_done, start.sha256)
    f = cfg.settings.impairment
    impairment = Impairment(impair_rng, f.loss, f.duplicate, f.delay_ms, f.reorder)
    counted = start.counters if start is not None else {}
    if impairment.active and "impairment" in counted:
        impairment.dropped, impairment.duplicated, impairment.reordered = (
            counted["impairment"][k] for k in ("dropped", "duplicated", "reordered"))
    core = make_core(cfg.settings.condition, cfg.module, cfg.settings.agreement, gossip_rng=gossip_rng,
                     gossip_interval=cfg.settings.gossip_interval)
    learner = Learner(module_stream(cfg.settings.seed, cfg.settings.run, cfg.module), None if start is None else start.theta)
    node = ModuleNode(cfg.module, cfg.settings.condition, learner, core,
                      episodes_done=0 if start is None else start.episodes_done)
    node.learned = [list(r) for r in counted.get("learned", [])]  # what its checkpoint's theta has learned from
    # Where it started: the theta the learner holds, hashed as a checkpoint file would be (equal to the file's iff equal).
    origin = {} if start is None else {"episodes_done": start.episodes_done, "sha256": checkpoint.sha256_of(learner.theta)}
    transport = ZenohTransport(cfg.zenoh, keys.module_subscription(cfg.module),
                               watch=keys.coordinator_token, token=keys.module_token(cfg.module),
                               seal=Seal(cfg.run_id, key, sender=cfg.module), impairment=impairment)
    rejected: Counter[str] = Counter(counted.get("rejected", {}))
    saved_at = node.episodes_done

    def counters() -> dict:
        every = rejected + transport.rejected + (core.rejected if core is not None else Counter())
        out = {"rejected": dict(sorted(every.items())), "learned": node.learned}
        if transport.impairment is not None:
            im = transport.impairment
            out["impairment"] = {"dropped": im.dropped, "duplicated": im.duplicated, "reordered": im.reordered}
        return out

    def save(sync: bool = False) -> None:
        streams = {"gossip": gossip_rng.bit_generator.state, "impairment": impair_rng.bit_generator.state}
        checkpoint.save(cfg.run_dir, cfg.module, Checkpoint(node.learner.theta, node.episodes_done, streams,
                                                            counters(), origin), sync)

    def refuse(reason: str, key: str, exc: Exception) -> None:
        rejected[reason] += 1
        total = sum(rejected.values())
        if total <= LOGGED_REJECTS:
            log.warning("rejected a message on %s: %s: %s (%d so far)", key, reason, exc, total)

    def send(outgoing) -> None:
        # A core sends one message object to several neighbours (in a row): one put on the key that
        # names them all; one put per neighbour when the run impairs the links, each link losing on its own.
        k = 0
        while k < len(outgoing):
            msg, to = outgoing[k].message, [outgoing[k].to]
            k += 1
            if to[0] == COORDINATOR_ID:
                transport.send(keys.coordinator_inbox, m.encode(msg))
                continue
            while k < len(outgoing) and outgoing[k].message is msg and outgoing[k].to != COORDINATOR_ID:
                to.append(outgoing[k].to)
                k += 1
            data = m.encode(msg)
            for group in ([j] for j in to) if transport.impairment is not None else [to]:
                transport.send(keys.module_exchange(*group), data, impaired=True)

    def check_alive(now: float) -> None:
        """ModuleFailed if the launcher is gone, or the coordinator never answered within the start timeout."""
        if launcher.gone():
            raise ModuleFailed("the launcher went away")
        if not node.registered and now - started > cfg.settings.start_timeout:
            raise ModuleFailed(f"no answer from the coordinator in {cfg.settings.start_timeout:g} s")

    # A hung module that is continued asks to rejoin; ZenohTransport.post is safe in a handler.
    signal.signal(signal.SIGCONT, lambda signum, frame: transport.post("continued"))
    try:
        while not transport.wait_matching(keys.coordinator_inbox, min(CHECK_EVERY, cfg.settings.start_timeout)):
            check_alive(time.monotonic())
        send([node.hello(os.getpid())])
        next_hello = time.monotonic() + cfg.settings.hello_interval
        last_heard = time.monotonic()
        rejoin = Rejoin(max(transport.lease / 2, CHECK_EVERY + 0.5), cfg.settings.return_timeout)
        after = time.monotonic()  # when the last recv returned: a long gap means the process did not run

        def token_back(how: str) -> None:
            """The coordinator's token is back (how: seen by the watch, or found by asking): Hello to rejoin."""
            nonlocal last_heard
            log.info("the coordinator's token is back after %.1f s (%s): saying Hello to rejoin",
                     time.monotonic() - rejoin.gone_at, how)
            rejoin.token_back()
            transport.wait_matching(keys.coordinator_inbox, SETTLE)  # a route to the coordinator, not only its token
            last_heard = time.monotonic()
            send([node.hello(os.getpid())])
        while node.stopped is None:
            now = time.monotonic()
            check_alive(now)
            if node.wakeup is not None and node.wakeup <= now:
                send(node.poll(now))  # gossip's own activations
            due = rejoin.due(now)
            if due == GIVE_UP:
                raise ModuleFailed(f"the coordinator went away (its token did not come back in {cfg.settings.return_timeout:g} s)")
            if due == ASK:
                if transport.alive(keys.coordinator_token, ASK_TIMEOUT):
                    token_back("found by asking")
                elif rejoin.not_found(now):
                    # Seen here about once in 15 hangs past the lease: zenoh links again but the token never
                    # returns to this session. A new session's watch finds it (its history) if it is there.
                    log.warning("the coordinator's token is still gone after %.1f s: opening a new zenoh session",
                                now - rejoin.gone_at)
                    transport.reopen()
            elif due == HELLO:
                log.info("the coordinator's token stayed through the stop: saying Hello to rejoin")
                send([node.hello(os.getpid())])
            if not node.registered:
                if now >= next_hello:
                    send([node.hello(os.getpid())])
                    next_hello = now + cfg.settings.hello_interval
                wait = max(0.0, next_hello - now)
            else:
                if now - last_heard > cfg.settings.idle_timeout:
                    raise ModuleFailed(f"nothing from the coordinator for {cfg.settings.idle_timeout:g} s")
                wait = cfg.settings.idle_timeout - (now - last_heard)
                if node.wakeup is not None:
                    wait = min(wait, max(0.0, node.wakeup - now))
            event = transport.recv(min(wait, rejoin.wait(now), CHECK_EVERY))
            after, ran_at = time.monotonic(), after
            if rejoin.ran(after - ran_at, after):
                log.info("%.1f s without running (lease %g s): saying Hello once the links are settled",
                         after - ran_at, transport.lease)
            if event is None:
                continue
            if isinstance(event, Wakeup):
                last_heard = after  # the time stopped is not the coordinator's silence
                if rejoin.quiet:
                    log.info("continued after a stop: saying Hello to rejoin")
                    send([node.hello(os.getpid())])
                continue
            if isinstance(event, Presence):
                if event.key != keys.coordinator_token:
                    continue
                if not event.alive:
                    # Also what a module stopped for longer than zenoh's lease sees once continued: its peers
                    # closed its links. Zenoh links again to the endpoints it connects to by itself, and the
                    # token comes back; a coordinator that is really gone does not (then: return_timeout).
                    # (A reopened session's old watch says it once more: not a new wait.)
                    if rejoin.token_gone(time.monotonic()):
                        log.warning("the coordinator's token went away: waiting up to %g s for it", cfg.settings.return_timeout)
                elif rejoin.gone_at is not None:
                    token_back("seen")
                continue
            assert isinstance(event, Delivery)
            last_heard = time.monotonic()
            try:
                msg = m.decode(event.payload)
            except ProtocolError as exc:
                refuse("malformed message", event.key, exc)
                continue
            try:
                outgoing = node.handle(msg, last_heard)
            except ProtocolError as exc:
                refuse(_reason(exc, "unexpected"), event.key, exc)
                continue
            if node.wants_hello:
                node.wants_hello = False
                if rejoin.quiet:
                    outgoing = [*outgoing, node.hello(os.getpid())]
            if (cfg.settings.checkpoint_every and node.episodes_done > saved_at
                    and node.episodes_done % cfg.settings.checkpoint_every == 0):
                # Saved before UpdateDone goes out: an episode the coordinator counts complete is on disk.
                save()
                saved_at = node.episodes_done
            send(outgoing)
        save(sync=True)
        send_bye = m.Bye(module=cfg.module, reason=f"theta saved after {node.episodes_done} episodes")
        transport.send(keys.coordinator_inbox, m.encode(send_bye))
        every = counters()["rejected"]
        if every:
            log.warning("rejected %d message(s) in all: %s", sum(every.values()), every)
        return 0
    except ModuleFailed as exc:
        log.error("%s; stopping (theta after %d episodes kept)", exc, node.episodes_done)
        if node.episodes_done > saved_at:
            # A new generation only: the one of the last completed episode must stay for a resume.
            save()
        return 1
    finally:
        transport.close()
        transport.wire.write(wire_file(cfg.run_dir, cfg.module), process=f"module-{cfg.module}", module=cfg.module)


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
