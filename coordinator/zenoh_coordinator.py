"""The coordinator process of the zenoh runtime: physics, clock, rewards; no learning.

Core objects: ``CoordinatorConfig``, ``Coordinator`` (one learning run over a
transport: ``start`` / ``run`` / ``finish``), ``RunAborted`` and ``main``
(``python -m coordinator.zenoh_coordinator ...``, started by
``coordinator.launcher``).

It computes what ``coordinator.engine.run_local`` computes, message by
message: the same ``Lattice`` rules, the same streams (N order keys per step
from ``coordinator_stream``; the modules draw their own decisions), the same
schedules and rewards. Per step:

- synchronous: one ``ObserveAll`` (every module's observation at the start
  of the step), N ``Act`` replies, then the moves in ascending key order;
- sequential: the same ``ObserveAll`` and N ``Act``s, then in key order each
  module's current observation is compared with the one it answered for; if
  an earlier move in this step changed it, the module is asked again
  (``Observe``; it reuses the step's uniform), and its move is applied at
  once. A decision depends only on the observation, so this is the
  sequential schedule exactly, with one round trip per step plus one per
  changed observation (docs/runtime.md).

Per episode: ``EpisodeStart`` (alpha, beta, T; alpha already multiplied by
alpha_scale for agree-rc and gossip), the steps, ``EpisodeEnd`` to every
module (its R_i = x_i(T) - x_i(0) and dx), the condition's end of episode,
then every module's ``UpdateDone``. Ends of episode: ``central`` sums the
modules' counters and sends the total back; the exchange conditions get a
``protocol.placement.Placement`` per module (faces, cell parity) before the
``EpisodeEnd`` and then the exchange clock
(``coordinator.exchange_clock``) runs: ``RoundTick``s (one broadcast when
every live module gets the same tick) against the modules' ``RoundDone``s
and the clock's deadlines. The modules exchange among themselves, module to
module; the coordinator sees only RoundDone. agree-step instead runs the
clock for k rounds after every time step, after a per-step Placement that
carries each module's displacement in the step. At the end: ``Shutdown``, every module's
``Bye``, and the run's files (``coordinator.results`` layout, plus
``timing.json`` and, on request, ``actions.npy``).

Protocol to the launcher on stdout, one line each: ``listening ENDPOINT``
(per listen endpoint), ``joined`` (the session is open), ``ready`` (every
module said Hello), ``progress K`` (episodes done), ``done``.
"""

import argparse
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.engine import RunResult
from coordinator.exchange_clock import ClockTiming, clock_for
from coordinator.lattice import Lattice, initial_cells
from coordinator.streams import coordinator_stream
from module_node.exchange import SCALED_CONDITIONS
from module_node.gaps import Schedule
from module_node.node import COORDINATOR
from module_node.process import theta_path
from protocol import experience
from protocol import messages as m
from protocol import placement
from protocol.errors import ProtocolError
from protocol.keys import Keys, check_run_id
from protocol.transport_zenoh import (
    LOOPBACK_ANY_PORT, Delivery, Presence, ZenohOptions, ZenohTransport, free_loopback_endpoint)
from scenarios.loader import CONDITIONS, Scenario, load

log = logging.getLogger("dgaps.coordinator")

TOTAL_SCHEME = "sparse"
"""Encoding of central's summed counters sent back to the modules."""
PROGRESS_INTERVAL = 0.25
"""Seconds between progress lines."""
TIMING_FILE = "timing.json"
ACTIONS_FILE = "actions.npy"


class RunAborted(Exception):
    """The run cannot go on: a module left, timed out, or the launcher went away."""


@dataclass(frozen=True, slots=True)
class CoordinatorConfig:
    """What the coordinator of one run is told."""

    run_id: str
    """The run's random id (every key contains it)."""
    scenario: Scenario
    """The scenario, with every override applied (N, T, episodes, schedules ...)."""
    condition: str
    """Learning condition."""
    seed: int
    """Root seed of the run's streams."""
    run: int
    """Run index r; files go to OUT/run-<r>/."""
    out: Path
    """Output directory."""
    record_actions: bool = False
    """Write OUT/run-<r>/actions.npy (episodes x T x N int8) for equivalence tests."""
    start_timeout: float = 120.0
    """Seconds to wait for every module's Hello."""
    reply_timeout: float = 30.0
    """Seconds to wait for any expected reply during the run."""
    clock: ClockTiming = ClockTiming(round_timeout=5.0)
    """The exchange clock's timeouts (a round times out only when a module fails to report)."""


_FACES = ((0, 1), (1, 0), (0, -1), (-1, 0))  # N, E, S, W


def placements(lattice: Lattice, episode: int, step: int, displacement) -> list[placement.Placement]:
    """Every module's Placement: live face neighbours N, E, S, W and cell parity."""
    pos = [(int(x), int(y)) for x, y in lattice.positions]
    at = {p: i for i, p in enumerate(pos)}
    return [
        placement.Placement(
            episode=episode, step=step, module=i,
            faces=tuple(at.get((x + dx, y + dy), placement.NO_FACE) for dx, dy in _FACES),
            parity=(x & 1, y & 1), displacement=int(displacement[i]))
        for i, (x, y) in enumerate(pos)
    ]


class Coordinator:
    """One learning run's physics and clock over `transport` (a ZenohTransport or alike)."""

    def __init__(self, cfg: CoordinatorConfig, transport):
        if cfg.condition not in CONDITIONS:
            raise ValueError(f"unknown condition {cfg.condition!r}")
        self.cfg = cfg
        self.t = transport
        self.keys = Keys(cfg.run_id)
        sc = cfg.scenario
        self.n = sc.robot.modules
        self.steps = sc.episode.steps
        self.episodes = sc.episode.episodes
        self.synchronous = sc.episode.schedule == "synchronous"
        self.cells = initial_cells(self.n, sc.robot.width)
        lr = sc.learning
        self.alphas = Schedule(lr.alpha_start, lr.alpha_end, lr.alpha_decay).values(0, self.episodes)
        self.betas = Schedule(lr.beta_start, lr.beta_end, lr.beta_decay).values(0, self.episodes)
        self.rng = coordinator_stream(cfg.seed, cfg.run)
        self.scale = lr.alpha_scale if cfg.condition in SCALED_CONDITIONS else 1.0
        self.clock = clock_for(cfg.condition, sc.agreement, cfg.clock)
        self.per_step = cfg.condition == "agree-step"
        self.k = sc.agreement.step_exchanges
        self.dx = np.zeros(self.episodes)
        self.moves = np.zeros(self.episodes, dtype=np.int64)
        self.rounds = np.zeros(self.episodes, dtype=np.int64)
        self.actions = np.zeros((self.episodes, self.steps, self.n), dtype=np.int8) if cfg.record_actions else None
        self.rejected = 0
        self.late = 0
        self.reasks = 0
        self.step_seconds: list[float] = []
        self.episode_seconds: list[float] = []
        self.startup_seconds = 0.0
        self._parent = os.getppid()
        self._control = [self.keys.module_control(i) for i in range(self.n)]
        self._placement = [self.keys.module_placement(i) for i in range(self.n)]

    # -- receiving -------------------------------------------------------------
    def _next(self, deadline: float, what: str, missing) -> m.Message:
        """The next valid message; RunAborted on timeout or when a module leaves."""
        while True:
            remaining = deadline - time.monotonic()
            event = self.t.recv(max(0.0, remaining)) if remaining > 0 else None
            if event is None:
                raise RunAborted(f"timed out waiting for {what} from module(s) {sorted(missing)}")
            if isinstance(event, Presence):
                i = self.keys.module_of_token(event.key)
                if i is not None and not event.alive and 0 <= i < self.n:
                    raise RunAborted(f"module {i} went away (while waiting for {what})")
                continue
            assert isinstance(event, Delivery)
            try:
                return m.decode(event.payload)
            except ProtocolError as exc:
                self._reject(f"undecodable message: {exc}")

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        if self.rejected <= 20:
            log.warning("rejected: %s (%d so far)", reason, self.rejected)

    def _collect(self, what: str, cls, episode: int, expected, step: int | None = None) -> dict[int, m.Message]:
        """One message of type cls for this episode (and step) from every module in expected."""
        got: dict[int, m.Message] = {}
        deadline = time.monotonic() + self.cfg.reply_timeout
        want = set(expected)
        while len(got) < len(want):
            msg = self._next(deadline, what, want - got.keys())
            sender = getattr(msg, "module", getattr(msg, "sender", None))
            if (type(msg) is cls and msg.episode == episode and sender in want and sender not in got
                    and (step is None or msg.step == step)):
                got[sender] = msg
            elif isinstance(msg, m.RoundDone) and msg.episode == episode:
                self.late += 1  # a report for a round the clock already closed
            else:
                self._reject(f"unexpected {msg.kind} while waiting for {what}")
        return got

    # -- sending ---------------------------------------------------------------
    def _broadcast(self, msg: m.Message) -> None:
        self.t.send(self.keys.broadcast, m.encode(msg))

    def _to(self, module: int, msg: m.Message) -> None:
        self.t.send(self._control[module], m.encode(msg))

    def _place(self, lattice: Lattice, e: int, step: int, displacement) -> None:
        for p in placements(lattice, e, step, displacement):
            self.t.send(self._placement[p.module], placement.encode(p))

    def _ticks(self, outbox) -> None:
        """Send the clock's ticks: one broadcast when every module gets the same one."""
        if not outbox:
            return
        ticks = {msg for _, msg in outbox}
        if len(ticks) == 1 and len(outbox) == self.n:
            self._broadcast(outbox[0][1])
            return
        for i, msg in outbox:
            self._to(i, msg)

    def _exchange(self, e: int, first_round: int = 0) -> int:
        """Run the exchange clock among the modules to its end; the rounds it used."""
        clock = self.clock
        self._ticks(clock.start(e, range(self.n), time.monotonic(), first_round))
        quiet_until = time.monotonic() + self.cfg.reply_timeout
        while not clock.done:
            now = time.monotonic()
            if clock.deadline is not None and now >= clock.deadline:
                self._ticks(clock.poll(now))
                continue
            wait = quiet_until - now if clock.deadline is None else min(clock.deadline, quiet_until) - now
            event = self.t.recv(max(0.0, wait))
            if event is None:
                if time.monotonic() >= quiet_until:
                    raise RunAborted(f"exchange of episode {e}: no RoundDone for {self.cfg.reply_timeout:g} s")
                continue
            if isinstance(event, Presence):
                i = self.keys.module_of_token(event.key)
                if i is not None and not event.alive and 0 <= i < self.n:
                    raise RunAborted(f"module {i} went away (during the exchange of episode {e})")
                continue
            try:
                msg = m.decode(event.payload)
            except ProtocolError as exc:
                self._reject(f"undecodable message: {exc}")
                continue
            if not isinstance(msg, m.RoundDone):
                self._reject(f"unexpected {msg.kind} during the exchange")
                continue
            quiet_until = time.monotonic() + self.cfg.reply_timeout
            self._ticks(clock.handle(msg, time.monotonic()))
        return clock.rounds

    # -- phases ----------------------------------------------------------------
    def start(self) -> None:
        """Wait for every module's Hello; answer each with its Neighbours."""
        t0 = time.perf_counter()
        lattice = Lattice(self.cells, self.cfg.scenario.robot.ground)
        # Load the compiled rules now rather than in the first step.
        lattice.observe(0)
        lattice.apply(0, 0)
        seen: set[int] = set()
        deadline = time.monotonic() + self.cfg.start_timeout
        while len(seen) < self.n:
            msg = self._next(deadline, "Hello", set(range(self.n)) - seen)
            if not isinstance(msg, m.Hello) or not 0 <= msg.module < self.n:
                self._reject(f"unexpected {msg.kind} before the start")
                continue
            # Answer every Hello: the module repeats it until an answer arrives.
            self._to(msg.module, m.Neighbours(episode=0, module=msg.module,
                                              neighbours=lattice.neighbours(msg.module), round=0))
            seen.add(msg.module)
        self.startup_seconds = time.perf_counter() - t0

    def run(self, progress=None) -> None:
        """Play and learn every episode; progress(k) with the episodes done so far."""
        last = time.monotonic()
        for e in range(self.episodes):
            if os.getppid() != self._parent:
                raise RunAborted("the launcher went away")
            self._episode(e)
            now = time.monotonic()
            if progress is not None and (now - last >= PROGRESS_INTERVAL or e == self.episodes - 1):
                progress(e + 1)
                last = now

    def _episode(self, e: int) -> None:
        t0 = time.perf_counter()
        everyone = range(self.n)
        lattice = Lattice(self.cells, self.cfg.scenario.robot.ground)
        x0 = lattice.positions[:, 0]
        self._broadcast(m.EpisodeStart(episode=e, alpha=float(self.alphas[e] * self.scale),
                                       beta=float(self.betas[e]), steps=self.steps))
        moves = 0
        rounds = 0
        x_before = x0
        for t in range(self.steps):
            ts = time.perf_counter()
            order = np.argsort(self.rng.random(self.n), kind="mergesort")
            observations = [lattice.observe(i) for i in everyone]
            self._broadcast(m.ObserveAll(episode=e, step=t, observations=observations))
            acts = self._collect("Act", m.Act, e, everyone, step=t)
            for i in order.tolist():
                a = acts[i].action
                if not self.synchronous:
                    o = lattice.observe(i)
                    if o != observations[i]:
                        # An earlier move of this step changed what i sees: ask again.
                        self.reasks += 1
                        self._to(i, m.Observe(episode=e, step=t, module=i, observation=o))
                        a = self._collect("Act", m.Act, e, (i,), step=t)[i].action
                if lattice.apply(i, a):
                    moves += 1
                if self.actions is not None:
                    self.actions[e, t, i] = a
            self.step_seconds.append(time.perf_counter() - ts)
            if self.per_step:
                x_now = lattice.positions[:, 0]
                self._place(lattice, e, t, x_now - x_before)
                x_before = x_now
                rounds += self._exchange(e, first_round=t * self.k)
        rewards = (lattice.positions[:, 0] - x0).astype(np.float64)
        dx = rewards.mean()
        self.dx[e] = dx
        self.moves[e] = moves
        if self.clock is not None:
            self._place(lattice, e, self.steps, np.zeros(self.n, dtype=np.int64))
        for i in everyone:
            self._to(i, m.EpisodeEnd(episode=e, module=i, reward=float(rewards[i]), mean_reward=float(dx)))
        if self.cfg.condition == "central":
            self._central(e, float(dx))
        elif self.clock is not None and not self.per_step:
            rounds = self._exchange(e)
        self.rounds[e] = rounds
        self._collect("UpdateDone", m.UpdateDone, e, everyone)
        self.episode_seconds.append(time.perf_counter() - t0)

    def _central(self, e: int, dx: float) -> None:
        """Sum every module's counters and send the total back (the central oracle)."""
        shares = self._collect("ExperienceShare", m.ExperienceShare, e, range(self.n))
        total = np.zeros((experience.N_OBSERVATIONS, experience.N_ACTIONS))
        for i in range(self.n):
            total += experience.decode(shares[i].experience)
        self._broadcast(m.ExperienceShare(episode=e, round=0, sender=COORDINATOR, reward=dx,
                                          experience=experience.encode(total, TOTAL_SCHEME)))

    def finish(self) -> RunResult:
        """Shut the modules down, gather their theta and write the run's files."""
        self._broadcast(m.Shutdown(reason="run complete"))
        left: set[int] = set()
        deadline = time.monotonic() + self.cfg.reply_timeout
        while len(left) < self.n:
            remaining = deadline - time.monotonic()
            event = self.t.recv(remaining) if remaining > 0 else None
            if event is None:
                raise RunAborted(f"module(s) {sorted(set(range(self.n)) - left)} did not say Bye")
            if isinstance(event, Presence):
                i = self.keys.module_of_token(event.key)
                if i is not None and not event.alive:
                    left.add(i)  # gone: its theta file tells whether it was saved
                continue
            try:
                msg = m.decode(event.payload)
            except ProtocolError as exc:
                self._reject(f"undecodable message: {exc}")
                continue
            if isinstance(msg, m.Bye) and 0 <= msg.module < self.n:
                left.add(msg.module)
        return self._write()

    def _write(self) -> RunResult:
        run_dir = results.run_dir(self.cfg.out, self.cfg.run)
        thetas = []
        for i in range(self.n):
            path = theta_path(run_dir, i)
            note = path.with_suffix(".json")
            if not note.exists() or json.loads(note.read_text())["episodes_done"] != self.episodes:
                raise RunAborted(f"module {i} did not save its theta after {self.episodes} episodes ({path})")
            thetas.append(np.load(path))
        if self.cfg.condition == "central":
            if any(not np.array_equal(thetas[0], th) for th in thetas[1:]):
                raise RunAborted("central: the modules' copies of the shared theta differ")
            theta = thetas[0]
        else:
            theta = np.stack(thetas)
        result = RunResult(dx=self.dx, alpha=self.alphas, beta=self.betas, moves=self.moves,
                           rounds=self.rounds, theta=theta, actions=self.actions)
        run_dir.mkdir(parents=True, exist_ok=True)
        if self.actions is not None:
            results.save_array(run_dir / ACTIONS_FILE, self.actions)
        results.atomic_write_bytes(run_dir / TIMING_FILE, (json.dumps(self.timing(), indent=2) + "\n").encode())
        results.write_run(self.cfg.out, self.cfg.run, result)
        return result

    def timing(self) -> dict:
        """What the run's clock measured (written to timing.json)."""
        steps = np.asarray(self.step_seconds) * 1e3
        eps = np.asarray(self.episode_seconds) * 1e3
        return {
            "modules": self.n, "steps": self.steps, "episodes": len(eps),
            "schedule": "synchronous" if self.synchronous else "sequential",
            "condition": self.cfg.condition,
            "startup_s": round(self.startup_seconds, 4),
            "step_ms_median": float(np.median(steps)) if len(steps) else None,
            "step_ms_mean": float(steps.mean()) if len(steps) else None,
            "episode_ms_median": float(np.median(eps)) if len(eps) else None,
            "episode_ms_mean": float(eps.mean()) if len(eps) else None,
            "reasks_per_step": self.reasks / len(steps) if len(steps) else 0.0,
            "rejected_messages": self.rejected,
            "late_round_reports": self.late,
        }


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
    p.add_argument("--start-timeout", type=float, default=120.0, metavar="SECONDS", help="wait this long for every Hello (default: 120)")
    p.add_argument("--reply-timeout", type=float, default=30.0, metavar="SECONDS", help="wait this long for any reply (default: 30)")
    p.add_argument("--round-timeout", type=float, default=5.0, metavar="SECONDS",
                   help="an exchange round closes after this long without every report (default: 5)")
    p.add_argument("--flood-period", type=float, default=ClockTiming().flood_period, metavar="SECONDS",
                   help=f"flood-id: length of one flooding round (default: {ClockTiming().flood_period})")


def _open(args, keys: Keys) -> tuple[ZenohTransport, list[str]]:
    """The coordinator's transport; a listen endpoint ending in :0 gets a free port (retried if taken)."""
    listen = args.listen if args.listen is not None else ([] if args.zenoh_config else [LOOPBACK_ANY_PORT])
    for attempt in range(5):
        chosen = [free_loopback_endpoint() if e == LOOPBACK_ANY_PORT else e for e in listen]
        options = ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect), listen=tuple(chosen))
        try:
            return ZenohTransport(options, keys.coordinator_inbox, watch=keys.module_tokens,
                                  token=keys.coordinator_token), chosen
        except ConnectionError:
            if LOOPBACK_ANY_PORT not in listen or attempt == 4:
                raise
    raise AssertionError("unreachable")


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.zenoh_coordinator",
                                description="The coordinator process of a dgaps run over zenoh.")
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s coordinator: %(message)s")
    signal.signal(signal.SIGTERM, _terminate)
    try:
        check_run_id(args.run_id)
        cfg = CoordinatorConfig(
            run_id=args.run_id, scenario=load(args.scenario), condition=args.condition, seed=args.seed,
            run=args.run, out=args.out, record_actions=args.record_actions,
            start_timeout=args.start_timeout, reply_timeout=args.reply_timeout,
            clock=ClockTiming(round_timeout=args.round_timeout, flood_period=args.flood_period))
        keys = Keys(args.run_id)
        transport, listening = _open(args, keys)
    except (ValueError, ConnectionError) as exc:
        log.error("%s", exc)
        return 2
    finished = False
    try:
        for e in listening:
            print(f"listening {e}", flush=True)
        print("joined", flush=True)
        coordinator = Coordinator(cfg, transport)
        coordinator.start()
        print("ready", flush=True)
        coordinator.run(progress=lambda k: print(f"progress {k}", flush=True))
        coordinator.finish()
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
                transport.send(keys.broadcast, m.encode(m.Shutdown(reason="coordinator stopping")))
            except Exception as exc:  # the session may be half closed already
                log.warning("could not broadcast Shutdown: %s", exc)
        transport.close()


if __name__ == "__main__":
    sys.exit(main())
