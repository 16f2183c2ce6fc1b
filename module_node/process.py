"""The module process: one robot module as one OS process on zenoh.

Core objects: ``ModuleConfig`` (everything a module process is told on its
command line), ``add_arguments`` / ``config_from_args``, ``run_module`` (the
process's life: join, say Hello, serve, save theta, say Bye) and ``main``
(``python -m module_node ...``).

The process owns one zenoh session (``protocol.transport_zenoh``): it
subscribes to its own keys and the broadcast (``Keys.module_subscription``),
declares its liveliness token and watches the coordinator's. Decisions and
exchanges are ``module_node.node.ModuleNode``'s; this file only moves bytes,
logs rejected messages and writes theta: every ``checkpoint_every`` episodes
and at the end, to ``RUN_DIR/modules/module-<i>.npy`` with
``module-<i>.json`` beside it (episodes completed), both written atomically.

Exit status: 0 after a Shutdown (theta saved); 1 when the coordinator went
away or went silent for ``idle_timeout`` seconds, or the start failed.
"""

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator import results
from coordinator.streams import gossip_stream, module_stream
from module_node.exchange import make_core
from module_node.learner import Learner, warm_kernels
from module_node.node import COORDINATOR, ModuleNode
from protocol import messages as m
from protocol import placement
from protocol.errors import ProtocolError
from protocol.keys import Keys, check_run_id
from protocol.transport_zenoh import LOOPBACK_ANY_PORT, Delivery, Presence, ZenohOptions, ZenohTransport
from scenarios.loader import CONDITIONS, Agreement, ScenarioError, load_text, with_overrides

log = logging.getLogger("dgaps.module")

MODULES_DIR = "modules"
LOGGED_REJECTS = 20
"""Rejected messages logged one by one; after that only counted."""


@dataclass(frozen=True, slots=True)
class ModuleConfig:
    """What one module process is told at start."""

    run_id: str
    """The run's random id (every key contains it)."""
    module: int
    """This module's id."""
    seed: int
    """Root seed of the run's streams."""
    run: int
    """Run index r (selects the module's stream (r, 1, i))."""
    condition: str
    """Learning condition (DESIGN.md 3)."""
    run_dir: Path
    """The run's directory; theta goes to RUN_DIR/modules/."""
    zenoh: ZenohOptions
    """How to join the zenoh network."""
    agreement: Agreement = Agreement()
    """The exchange settings (the scenario's [agreement] section)."""
    gossip_interval: float = 0.001
    """gossip: seconds one unit of activation delay lasts."""
    checkpoint_every: int = 0
    """Save theta every K episodes (0: only at the end)."""
    hello_interval: float = 0.2
    """Seconds between Hellos until the coordinator answers."""
    start_timeout: float = 120.0
    """Give up when the coordinator has not answered a Hello in this many seconds."""
    idle_timeout: float = 300.0
    """Give up when nothing arrives for this many seconds (a hung coordinator)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-id", required=True, help="the run's id (from the launcher)")
    p.add_argument("--module", type=int, required=True, metavar="I", help="this module's id")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="root seed of the run's streams")
    p.add_argument("--run", type=int, default=0, metavar="R", help="run index (default: 0)")
    p.add_argument("--condition", required=True, choices=CONDITIONS, help="learning condition")
    p.add_argument("--run-dir", type=Path, required=True, metavar="DIR", help="the run's directory (theta is saved under it)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on; repeatable (default without --zenoh-config: {LOOPBACK_ANY_PORT})")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")
    p.add_argument("--agreement", action="append", default=[], metavar="KEY=VALUE",
                   help="one [agreement] setting, TOML syntax, e.g. tolerance=1e-6; repeatable (default: the defaults)")
    p.add_argument("--gossip-interval", type=float, default=0.001, metavar="SECONDS",
                   help="gossip: seconds per unit of activation delay (default: 0.001)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="K", help="save theta every K episodes (default: only at the end)")
    p.add_argument("--start-timeout", type=float, default=120.0, metavar="SECONDS", help="wait this long for the coordinator (default: 120)")
    p.add_argument("--idle-timeout", type=float, default=300.0, metavar="SECONDS",
                   help="give up after this long without a message (default: 300)")


def config_from_args(args) -> ModuleConfig:
    check_run_id(args.run_id)
    for name in ("module", "seed", "run", "checkpoint_every"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be non-negative, got {getattr(args, name)}")
    for name in ("start_timeout", "idle_timeout"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    if not args.gossip_interval > 0:
        raise ValueError(f"--gossip-interval must be positive, got {args.gossip_interval}")
    try:
        agreement = with_overrides(load_text(""), [f"agreement.{a}" for a in args.agreement]).agreement
    except ScenarioError as exc:
        raise ValueError(f"--agreement: {exc}") from None
    listen = args.listen if args.listen is not None else ([] if args.zenoh_config else [LOOPBACK_ANY_PORT])
    return ModuleConfig(
        run_id=args.run_id, module=args.module, seed=args.seed, run=args.run, condition=args.condition,
        run_dir=args.run_dir, checkpoint_every=args.checkpoint_every, agreement=agreement,
        gossip_interval=args.gossip_interval,
        zenoh=ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect), listen=tuple(listen)),
        start_timeout=args.start_timeout, idle_timeout=args.idle_timeout,
    )


def theta_path(run_dir: Path, module: int) -> Path:
    """Where module `module` saves its theta in run_dir."""
    return Path(run_dir) / MODULES_DIR / f"module-{module}.npy"


def save_theta(run_dir: Path, module: int, theta, episodes_done: int) -> None:
    """theta to module-<i>.npy, then module-<i>.json (episodes completed), each atomically."""
    path = theta_path(run_dir, module)
    path.parent.mkdir(parents=True, exist_ok=True)
    results.save_array(path, theta)
    note = {"module": module, "episodes_done": episodes_done}
    results.atomic_write_bytes(path.with_suffix(".json"), (json.dumps(note) + "\n").encode())


class ModuleFailed(Exception):
    """The module process cannot go on (no coordinator, silence, start failure)."""


def run_module(cfg: ModuleConfig) -> int:
    """The module process's life; returns its exit status."""
    keys = Keys(cfg.run_id)
    warm_kernels()
    core = make_core(cfg.condition, cfg.module, cfg.agreement, gossip_rng=gossip_stream(cfg.seed, cfg.run, cfg.module),
                     gossip_interval=cfg.gossip_interval)
    node = ModuleNode(cfg.module, cfg.condition, Learner(module_stream(cfg.seed, cfg.run, cfg.module)), core)
    place_key = keys.module_placement(cfg.module)
    transport = ZenohTransport(cfg.zenoh, keys.module_subscription(cfg.module),
                               watch=keys.coordinator_token, token=keys.module_token(cfg.module))
    rejected = 0
    saved_at = 0

    def send(outgoing) -> None:
        # A core sends one message object to several neighbours: encode it once.
        encoded: dict[int, bytes] = {}
        for out in outgoing:
            data = encoded.get(id(out.message))
            if data is None:
                data = encoded[id(out.message)] = m.encode(out.message)
            transport.send(keys.coordinator_inbox if out.to == COORDINATOR else keys.module_exchange(out.to), data)

    try:
        transport.wait_matching(keys.coordinator_inbox, cfg.start_timeout)
        start = time.monotonic()
        send([node.hello(os.getpid())])
        next_hello = start + cfg.hello_interval
        last_heard = start
        while node.stopped is None:
            now = time.monotonic()
            if node.wakeup is not None and node.wakeup <= now:
                send(node.poll(now))  # gossip's own activations
            if not node.registered:
                if now - start > cfg.start_timeout:
                    raise ModuleFailed(f"no answer from the coordinator in {cfg.start_timeout:g} s")
                if now >= next_hello:
                    send([node.hello(os.getpid())])
                    next_hello = now + cfg.hello_interval
                wait = max(0.0, next_hello - now)
            else:
                if now - last_heard > cfg.idle_timeout:
                    raise ModuleFailed(f"nothing from the coordinator for {cfg.idle_timeout:g} s")
                wait = cfg.idle_timeout - (now - last_heard)
                if node.wakeup is not None:
                    wait = min(wait, max(0.0, node.wakeup - now))
            event = transport.recv(wait)
            if event is None:
                continue
            if isinstance(event, Presence):
                if event.key == keys.coordinator_token and not event.alive:
                    raise ModuleFailed("the coordinator went away")
                continue
            assert isinstance(event, Delivery)
            last_heard = time.monotonic()
            try:
                if event.key == place_key:
                    outgoing = node.place(placement.decode(event.payload), last_heard)
                else:
                    outgoing = node.handle(m.decode(event.payload), last_heard)
            except ProtocolError as exc:
                rejected += 1
                if rejected <= LOGGED_REJECTS:
                    log.warning("rejected a message on %s: %s (%d so far)", event.key, exc, rejected)
                continue
            send(outgoing)
            if cfg.checkpoint_every and node.episodes_done >= saved_at + cfg.checkpoint_every:
                save_theta(cfg.run_dir, cfg.module, node.learner.theta, node.episodes_done)
                saved_at = node.episodes_done
        save_theta(cfg.run_dir, cfg.module, node.learner.theta, node.episodes_done)
        send_bye = m.Bye(module=cfg.module, reason=f"theta saved after {node.episodes_done} episodes")
        transport.send(keys.coordinator_inbox, m.encode(send_bye))
        if rejected:
            log.warning("rejected %d message(s) in all", rejected)
        if core is not None and core.rejected:
            log.warning("exchange core rejected: %s", dict(core.rejected))
        return 0
    except ModuleFailed as exc:
        log.error("%s; stopping (theta after %d episodes kept)", exc, node.episodes_done)
        save_theta(cfg.run_dir, cfg.module, node.learner.theta, node.episodes_done)
        return 1
    finally:
        transport.close()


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
