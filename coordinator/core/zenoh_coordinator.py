"""The coordinator process of the zenoh runtime: the core's driver over one zenoh session.

Core objects: ``ZenohCoordinator`` (``prepare`` / ``run`` / ``write``: the
core ``coordinator.core.coordinator_core.CoordinatorCore`` driven over a
transport, the run's files, the launcher's lines and fault requests),
``add_arguments`` and ``main`` (``python -m
coordinator.core.zenoh_coordinator ...``, started by
``coordinator.processes.launcher``).

This file does the I/O the core leaves out, and decides nothing: it turns
the transport's deliveries into events (a message its transport checked,
``Received``; a module's liveliness token gone, ``ModuleGone``; nothing
before the core's deadline, ``Timer``) and carries out the core's effects
(``coordinator.core.effects``): messages sealed and put on the module's
control key or the broadcast key, journal rows and the checkpoint
(``coordinator.core.journal``), fault events, log lines, launcher lines
on stdout and fault requests (``coordinator.faults.fault_control``). A
watched run (``--watch``) also hands every effect and event to a
``coordinator.viz.tap.Tap`` and puts each episode it closes on the watch
key (``protocol.telemetry``) once a watcher subscribed (until then they
are held, so that a watcher slow to start misses nothing and the run does
not wait for it), and at the end the run's end, after waiting up to the
start timeout for a watcher. The
core is driven with ``time.monotonic``, so that a step of the wall clock
neither fires nor holds back a timeout; it dates events by the wall clock's
time at its start (the launcher's clock, so that a fault's injection time
and its detection compare). A launcher that
goes away (the parent process changes) aborts the run. At the end it reads
every module's theta from its checkpoint and writes the run's files
(``coordinator.results`` layout, plus ``timing.json``, ``faults.json`` and,
on request, ``actions.npy``); on its way out, whatever the ending, its
transport's wire counts (``protocol.wire_count``).

Protocol to the launcher on stdout, one line each: ``listening ENDPOINT``
(per listen endpoint), ``resume P`` (resuming after P episodes), ``expect
I J ...`` (the modules to start), ``joined`` (the session is open),
``ready`` (every expected module said Hello), ``progress K`` (episodes
done), ``lost I HOW``, ``fault ...`` requests, ``done``.
"""


import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.faults import fault_plan
from coordinator.core.coordinator_core import CoordinatorConfig, CoordinatorCore
from coordinator.core.effects import (
    AskLauncher, Broadcast, LauncherAnswer, Log, ModuleGone, Received, Record, Row, RunAborted,
    SaveState, Say, Send, Timer)
from coordinator.core.exchange_clock import ClockTiming
from coordinator.faults.fault_control import FaultControl
from coordinator.core.journal import EventLog, Journal, save_state
from coordinator.core.resume_point import resume_point
from module_node import checkpoint
from module_node.parent import CHECK_EVERY, LauncherWatch, exit_on_sigterm
from coordinator.viz.tap import Tap
from protocol import experience, files, telemetry
from protocol import messages as m
from protocol.constants import FLOOD_PERIOD, REPLY_TIMEOUT, ROUND_TIMEOUT, START_TIMEOUT
from protocol.envelope import Seal, run_key
from protocol.identity import identity_from
from protocol.keys import Keys, check_run_id
from protocol.messages import COORDINATOR_ID
from protocol.transport_zenoh import (
    LOOPBACK_ANY_PORT, MessageTransport, Presence, ZenohOptions, free_loopback_endpoint)
from protocol.wire_count import spool_file, wire_file
from scenarios.conditions import CONDITIONS
from scenarios.loader import load

log = logging.getLogger("dgaps.coordinator")

TELEMETRY_KIND = "telemetry"
"""The kind the wire counts give the episodes put on the watch key (no protocol message: protocol.telemetry)."""
TIMING_FILE = "timing.json"
ACTIONS_FILE = "actions.npy"
FAULTS_FILE = "faults.json"


class ZenohCoordinator:
    """The core of `cfg` over `transport`, its files in `out`/run-<r>/, its launcher on `say` and `control`."""

    def __init__(self, cfg: CoordinatorConfig, out: Path, transport=None, control: FaultControl | None = None,
                 say=print):
        self.core = CoordinatorCore(cfg, launcher=control is not None)
        self.cfg = cfg
        self.out = out
        self.transport = transport
        self.control = control
        self.say = say
        self.keys = Keys(cfg.run_id)
        self.run_dir = results.run_dir(out, cfg.run)
        self.journal = Journal(self.run_dir, cfg.run)
        self.events = EventLog(self.run_dir)
        self._control_keys = [self.keys.module_control(i) for i in range(self.core.n)]
        self._launcher = LauncherWatch()
        self.tap = Tap(self.core.n, self.core.steps) if cfg.watch else None
        self._views: list[bytes] = []  # episodes held until a watcher subscribes

    def prepare(self) -> None:
        """Open the journal and the event log: fresh, or (resume) from the checkpoint."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if not self.cfg.resume:
            self.journal.start(0)
            self.events.start()
            return
        try:
            point = resume_point(self.run_dir, self.cfg.run, self.core.n)
        except ValueError as exc:
            raise RunAborted(f"--resume: {exc} (the run needs --checkpoint-every K)") from None
        if point.notice() is not None:
            log.warning("%s", point.notice())
        p = self.core.check_resume(point.state)
        rows = self.journal.start(p)
        self.events.start(self.core.kept_event(p))
        self._carry_out(self.core.resume(point.state, rows, self.events.events))

    def run(self) -> None:
        """Drive the core to the run's end: events in, effects out."""
        self._carry_out(self.core.start(time.monotonic(), wall=time.time()))
        while not self.core.done:
            if self._launcher.gone():
                raise RunAborted("the launcher went away")
            deadline = self.core.deadline
            wait = CHECK_EVERY if deadline is None else min(CHECK_EVERY, max(0.0, deadline - time.monotonic()))
            event = self._next_event(wait)
            if self.tap is not None:
                self.tap.event(event)
            self._carry_out(self.core.handle(event, time.monotonic()))
        if self.tap is not None:
            if not self.transport.wait_matching(self.keys.watch, self.cfg.start_timeout):
                log.warning("no watcher subscribed to %s: the run's episodes were not shown", self.keys.watch)
            self._views.append(telemetry.encode(telemetry.RunEnd(self.core.episodes)))
            self._show()

    def _next_event(self, timeout: float | None):
        delivery = self.transport.recv(timeout)
        if delivery is None:
            return Timer()
        if isinstance(delivery, Presence):
            i = self.keys.module_of_token(delivery.key)
            return Timer() if i is None or delivery.alive else ModuleGone(i)
        return Received(delivery.message)

    def _carry_out(self, effects) -> None:
        pending = list(effects)
        while pending:
            effect = pending.pop(0)
            if self.tap is not None:
                view = self.tap.effect(effect)
                if view is not None:
                    self._views.append(telemetry.encode(view))
                    self._show()
            if isinstance(effect, Send):
                self.transport.send(self._control_keys[effect.module], effect.message)
            elif isinstance(effect, Broadcast):
                self.transport.send(self.keys.broadcast, effect.message)
            elif isinstance(effect, Say):
                self.say(effect.line, flush=True)
            elif isinstance(effect, Log):
                log.log(effect.level, "%s", effect.text)
            elif isinstance(effect, Row):
                self.journal.append(effect.episode, effect.alpha, effect.beta, effect.dx, effect.moves, effect.rounds)
            elif isinstance(effect, SaveState):
                save_state(self.run_dir, effect.state)
            elif isinstance(effect, Record):
                self.events.append(effect.event)
            elif isinstance(effect, AskLauncher):
                done_at, why = self.control.request(effect.index, effect.action, effect.module)
                pending = self.core.handle(LauncherAnswer(effect.index, done_at, why), time.monotonic()) + pending

    def _show(self) -> None:
        """Put the held episodes on the watch key, if a watcher is there."""
        if self._views and self.transport.matched(self.keys.watch):
            for data in self._views:
                self.transport.send_body(self.keys.watch, data, TELEMETRY_KIND)
            self._views = []

    def write(self):
        """Every module's theta from its checkpoint, and the run's files; the RunResult."""
        episodes = self.core.episodes
        thetas, notes = [], {}
        for i in range(self.core.n):
            ckpt = checkpoint.load(self.run_dir, i)
            if i in self.core.members.live and (ckpt is None or ckpt.episodes_done != episodes):
                raise RunAborted(f"module {i} did not save its theta after {episodes} episodes "
                                 f"({checkpoint.theta_path(self.run_dir, i)})")
            # A lost module's theta is its last checkpoint's (zero if it never saved one).
            thetas.append(np.zeros(experience.TABLE_SHAPE) if ckpt is None else ckpt.theta)
            notes[i] = {} if ckpt is None else {**ckpt.counters, "episodes_done": ckpt.episodes_done,
                                                "origin": ckpt.origin}
        result = self.core.result(thetas)
        if result.actions is not None:
            files.save_array(self.run_dir / ACTIONS_FILE, result.actions)
        timing = self.core.timing(getattr(self.transport, "rejected", None), notes)
        files.atomic_write_bytes(self.run_dir / TIMING_FILE, (json.dumps(timing, indent=2) + "\n").encode())
        report = self.core.fault_report(notes)
        files.atomic_write_bytes(self.run_dir / FAULTS_FILE, (json.dumps(report, indent=2) + "\n").encode())
        results.write_run(self.out, self.cfg.run, result)
        return result


# ---------------------------------------------------------------------------
# The process


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file, every override applied (the launcher writes run-<r>/scenario.toml)")
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument("--condition", required=True, choices=CONDITIONS, help="learning condition")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="root seed of the run's streams")
    p.add_argument("--run", type=int, default=0, metavar="R", help="run index (default: 0)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (files go to DIR/run-<r>/)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on; repeatable; {LOOPBACK_ANY_PORT} picks a free port "
                        f"(default without --zenoh-config: {LOOPBACK_ANY_PORT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to connect to; repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")
    p.add_argument("--record-actions", action="store_true", help="write run-<r>/actions.npy")
    p.add_argument("--start-timeout", type=float, default=START_TIMEOUT, metavar="SECONDS",
                   help=f"wait this long for every Hello (default: {START_TIMEOUT:g})")
    p.add_argument("--reply-timeout", type=float, default=REPLY_TIMEOUT, metavar="SECONDS",
                   help=f"a module that takes longer to answer is lost (default: {REPLY_TIMEOUT:g})")
    p.add_argument("--round-timeout", type=float, default=ROUND_TIMEOUT, metavar="SECONDS",
                   help=f"an exchange round closes after this long without every report (default: {ROUND_TIMEOUT:g})")
    p.add_argument("--flood-period", type=float, default=FLOOD_PERIOD, metavar="SECONDS",
                   help=f"flood-id: length of one flooding round (default: {FLOOD_PERIOD:g})")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="K",
                   help="write the coordinator's checkpoint every K episodes, as the modules do (default: never)")
    p.add_argument("--identity", type=Path, metavar="DIR",
                   help="the run's key files (protocol.identity): sign as the coordinator, take only what its sender "
                        "signed (default: the run key's tag alone)")
    p.add_argument("--resume", action="store_true", help="continue the run in DIR/run-<r>/ from its checkpoint")
    p.add_argument("--watch", action="store_true",
                   help="put every episode on the watch key for a watcher (coordinator.viz.observer), once one subscribed")
    p.add_argument("--fault-control", action="store_true",
                   help="carry out the scenario's kill/hang faults through the launcher (requests on stdout, answers on stdin)")


def _open(args, keys: Keys, seal: Seal) -> tuple[MessageTransport, list[str]]:
    """The coordinator's transport; a listen endpoint ending in :0 gets a free port (retried if taken)."""
    listen = args.listen if args.listen is not None else ([] if args.zenoh_config else [LOOPBACK_ANY_PORT])
    for attempt in range(5):
        chosen = [free_loopback_endpoint() if e == LOOPBACK_ANY_PORT else e for e in listen]
        options = ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect), listen=tuple(chosen))
        try:
            return MessageTransport(options, keys.coordinator_inbox, seal=seal, watch=keys.module_tokens,
                                    token=keys.coordinator_token), chosen
        except ConnectionError:
            if LOOPBACK_ANY_PORT not in listen or attempt == 4:
                raise
    raise AssertionError("unreachable")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.core.zenoh_coordinator",
                                description="The coordinator process of a dgaps run over zenoh.")
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s coordinator: %(message)s")
    exit_on_sigterm()
    try:
        check_run_id(args.run_id)
        scenario = load(args.scenario)
        sc = scenario
        plan = fault_plan.plan(sc.faults, args.seed, args.run, sc.robot.modules, sc.episode.episodes, sc.episode.steps)
        cfg = CoordinatorConfig(
            run_id=args.run_id, scenario=scenario, condition=args.condition, seed=args.seed,
            run=args.run, record_actions=args.record_actions,
            start_timeout=args.start_timeout, reply_timeout=args.reply_timeout,
            clock=ClockTiming(round_timeout=args.round_timeout, flood_period=args.flood_period),
            checkpoint_every=args.checkpoint_every, resume=args.resume, plan=tuple(plan), watch=args.watch)
        control = FaultControl(sys.stdout, sys.stdin.fileno(), args.start_timeout) if args.fault_control else None
        keys = Keys(args.run_id)
        key, authenticated = run_key(args.run_id)
        if not authenticated:
            log.warning("DGAPS_RUN_KEY is not set: messages are checked for the run id but not authenticated")
        coordinator = ZenohCoordinator(cfg, args.out, None, control)
    except (ValueError, ConnectionError) as exc:
        log.error("%s", exc)
        return 2
    try:
        coordinator.prepare()
    except RunAborted as exc:
        log.error("%s", exc)
        return 2
    try:
        identity = identity_from(args.identity, COORDINATOR_ID)
        transport, listening = _open(args, keys, Seal(args.run_id, key, sender=COORDINATOR_ID, identity=identity))
    except (ValueError, ConnectionError) as exc:
        log.error("%s", exc)
        return 2
    coordinator.transport = transport
    transport.wire.spool_to(spool_file(coordinator.run_dir, None))
    finished = False
    try:
        for e in listening:
            print(f"listening {e}", flush=True)
        if cfg.resume:
            print(f"resume {coordinator.core.first_episode}", flush=True)
        print("expect " + " ".join(map(str, sorted(coordinator.core.members.live))), flush=True)
        print("joined", flush=True)
        coordinator.run()
        coordinator.write()
        finished = True
        print("done", flush=True)
        return 0
    except RunAborted as exc:
        log.error("run aborted: %s", exc)
        return 1
    except KeyboardInterrupt:
        log.error("interrupted")
        return 130
    finally:
        if not finished:
            try:
                transport.send(keys.broadcast, m.Shutdown(reason="coordinator stopping"))
            except Exception as exc:  # the session may be half closed already
                log.warning("could not broadcast Shutdown: %s", exc)
        transport.close()
        transport.wire.write(wire_file(coordinator.run_dir, None), process="coordinator", condition=cfg.condition,
                             seed=cfg.seed, run=cfg.run)


if __name__ == "__main__":
    sys.exit(main())
