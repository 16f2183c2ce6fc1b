"""The coordinator process of the zenoh runtime: physics, clock, rewards; no learning.

Core objects: ``CoordinatorConfig``, ``Coordinator`` (one learning run over a
transport: ``start`` / ``run`` / ``finish``), ``RunAborted`` and ``main``
(``python -m coordinator.runtime.zenoh_coordinator ...``, started by
``coordinator.runtime.launcher``).

It computes what ``coordinator.engine.local.run_local`` computes, message by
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
``protocol.messages.Placement`` per module (faces, cell parity) before the
``EpisodeEnd`` and then the exchange clock
(``coordinator.runtime.exchange_clock``) runs: ``RoundTick``s (one broadcast when
every live module gets the same tick) against the modules' ``RoundDone``s
and the clock's deadlines. The modules exchange among themselves, module to
module; the coordinator sees only RoundDone. agree-step instead runs the
clock for k rounds after every time step, after a per-step Placement that
carries each module's displacement in the step. At the end: ``Shutdown``, every module's
``Bye``, and the run's files (``coordinator.results`` layout, plus
``timing.json`` and, on request, ``actions.npy``).

Faults (docs/faults.md): the coordinator is the failure detector. A module
whose liveliness token goes (a kill), or that does not answer an expected
message within ``reply_timeout`` (a hang; during an exchange: that sends
nothing for that long), is lost: from then on an inert block that occupies
its cell, is asked nothing, is nobody's face and learns nothing. A loss
during an exchange is taken out of the clock, and its neighbours get a loss
notice (``Neighbours`` of the running episode) that takes effect from the
next round. A lost module that says Hello again (restarted, or continued)
rejoins at the next episode's start. The run's fault plan
(``coordinator.runtime.fault_plan``, from the scenario's ``[faults]``) is executed
here at its episode and step: partitions in the Placements, the rest asked
of the launcher (``coordinator.runtime.fault_control``). Every completed episode's
metrics row goes to a journal, every ``checkpoint_every`` episodes the
coordinator's state to ``coordinator.json`` (``coordinator.runtime.journal``), so
``--resume`` continues a run whose coordinator died.

Protocol to the launcher on stdout, one line each: ``listening ENDPOINT``
(per listen endpoint), ``resume P`` (resuming after P episodes), ``expect
I J ...`` (the modules to start), ``joined`` (the session is open),
``ready`` (every expected module said Hello), ``progress K`` (episodes
done), ``lost I HOW``, ``fault ...`` requests, ``done``.
"""


import argparse
import json
import logging
import os
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coordinator.runtime import fault_plan
from coordinator import results
from protocol import files
from coordinator.engine.local import RunResult
from coordinator.runtime.exchange_clock import ClockTiming, clock_for
from coordinator.runtime.fault_control import FaultControl
from coordinator.runtime.journal import EventLog, Journal, load_state, save_state
from coordinator.physics.lattice import Lattice, initial_cells
from protocol.streams import coordinator_stream
from module_node import checkpoint
from module_node.gaps import Schedule
from protocol.messages import COORDINATOR_ID
from protocol import experience
from protocol import messages as m
from protocol.envelope import Seal, run_key
from protocol.errors import ProtocolError
from protocol.keys import Keys, check_run_id
from protocol.transport_zenoh import (
    LOOPBACK_ANY_PORT, Delivery, Presence, ZenohOptions, ZenohTransport, free_loopback_endpoint)
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario, load

log = logging.getLogger("dgaps.coordinator")

TOTAL_SCHEME = "sparse"
"""Encoding of central's summed counters sent back to the modules."""
PROGRESS_INTERVAL = 0.25
"""Seconds between progress lines."""
TIMING_FILE = "timing.json"
ACTIONS_FILE = "actions.npy"
FAULTS_FILE = "faults.json"
LOGGED_REJECTS = 20
PROCESS_FAULTS = ("kill", "hang", "kill-coordinator")
"""Fault kinds the launcher carries out (signals, restarts)."""


class RunAborted(Exception):
    """The run cannot go on: every module is lost, the start failed, or the launcher went away."""


@dataclass(frozen=True, slots=True)
class CoordinatorConfig:
    """What the coordinator of one run is told."""

    run_id: str
    """The run's random id (every key contains it)."""
    scenario: Scenario
    """The scenario, with every override applied (N, T, episodes, schedules, faults ...)."""
    condition: str
    """Learning condition."""
    seed: int
    """Root seed of the run's streams."""
    run: int
    """Run index r; files go to OUT/run-<r>/."""
    out: Path
    """Output directory."""
    record_actions: bool = False
    """Write OUT/run-<r>/actions.npy (episodes x T x N int8, -1 where a module took no decision)."""
    start_timeout: float = 120.0
    """Seconds to wait for every module's Hello (and for a restarted module's)."""
    reply_timeout: float = 5.0
    """Seconds a module may take to answer (or, during an exchange, stay silent) before it counts as lost."""
    clock: ClockTiming = ClockTiming(round_timeout=1.0)
    """The exchange clock's timeouts (a round times out only when a module fails to report)."""
    checkpoint_every: int = 0
    """Write the coordinator's checkpoint every K episodes, as the modules do (0: never; no resume)."""
    resume: bool = False
    """Continue the run in OUT/run-<r>/ from its checkpoint."""
    plan: tuple = field(default_factory=tuple)
    """The run's resolved faults (coordinator.runtime.fault_plan.PlannedFault), executed at their episode and step."""


_FACES = ((0, 1), (1, 0), (0, -1), (-1, 0))  # N, E, S, W


def placements(lattice: Lattice, episode: int, step: int, displacement, live=None,
               cut=frozenset()) -> list[m.Placement]:
    """The Placement of every module in `live` (None: all): faces N, E, S, W among live modules, parity.

    A face to a module on the other side of a partition (``cut``: the group cut off) is free.
    """
    pos = [(int(x), int(y)) for x, y in lattice.positions]
    members = range(len(pos)) if live is None else sorted(live)
    at = {pos[i]: i for i in members}

    def face(i, j):
        return m.NO_FACE if j is None or ((i in cut) != (j in cut)) else j

    return [
        m.Placement(
            episode=episode, step=step, module=i,
            faces=[face(i, at.get((x + dx, y + dy))) for dx, dy in _FACES],
            parity=[x & 1, y & 1], displacement=int(displacement[i]))
        for i in members
        for x, y in (pos[i],)
    ]


def _sender(msg) -> int | None:
    return getattr(msg, "module", getattr(msg, "sender", None))


class Coordinator:
    """One learning run's physics and clock over `transport` (a ZenohTransport or alike)."""

    def __init__(self, cfg: CoordinatorConfig, transport, control: FaultControl | None = None, out=sys.stdout):
        if cfg.condition not in CONDITIONS:
            raise ValueError(f"unknown condition {cfg.condition!r}")
        if control is None and any(f.kind in PROCESS_FAULTS for f in cfg.plan):
            raise ValueError("kill, hang and kill-coordinator faults need the launcher (dgaps run)")
        self.cfg = cfg
        self.t = transport
        self.control = control
        self.out = out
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
        self.scale = lr.alpha_scale if CONDITIONS[cfg.condition].scaled else 1.0
        self.clock = clock_for(cfg.condition, sc.agreement, cfg.clock)
        self.per_step = cfg.condition == "agree-step"
        self.k = sc.agreement.step_exchanges
        self.dx = np.zeros(self.episodes)
        self.moves = np.zeros(self.episodes, dtype=np.int64)
        self.rounds = np.zeros(self.episodes, dtype=np.int64)
        self.actions = (np.full((self.episodes, self.steps, self.n), -1, dtype=np.int8)
                        if cfg.record_actions else None)
        self.rejected: Counter[str] = Counter()
        self.late = 0
        self.reasks = 0
        self.step_seconds: list[float] = []
        self.episode_seconds: list[float] = []
        self.round_timeouts: dict[int, int] = {}
        self.startup_seconds = 0.0
        self._parent = os.getppid()
        self._control = [self.keys.module_control(i) for i in range(self.n)]
        self.run_dir = results.run_dir(cfg.out, cfg.run)
        self.journal = Journal(self.run_dir, cfg.run)
        self.events = EventLog(self.run_dir)
        # Who takes part.
        self.live: set[int] = set(range(self.n))
        self.lost: dict[int, dict] = {}
        """Lost module -> how and when it was lost."""
        self.ever_lost: set[int] = set()
        self._hellos: dict[int, int] = {}  # lost module -> pid of its Hello since the loss
        self._injected: dict[int, tuple[int, float]] = {}  # module -> (fault index, when it was done)
        self._last_heard = np.zeros(self.n)
        self._faces: dict[int, tuple[int, ...]] = {}  # the faces each module was last told
        self._exchange_round: int | None = None  # first round of the exchange whose faces were told
        self.first_episode = 0
        self._e = 0
        self._t = 0
        self._started = False
        self._done_faults: set[int] = set()

    # -- the run's files ---------------------------------------------------------
    def _state(self, episodes_done: int) -> dict:
        return {"version": 1, "run_id": self.cfg.run_id, "condition": self.cfg.condition, "seed": self.cfg.seed,
                "run": self.cfg.run, "modules": self.n, "episodes_done": episodes_done,
                "rng": self.rng.bit_generator.state, "lost": {str(i): v for i, v in self.lost.items()},
                "ever_lost": sorted(self.ever_lost), "rejected": dict(self.rejected), "late": self.late,
                "reasks": self.reasks}

    def prepare(self) -> None:
        """Open the journal and the event log: fresh, or (resume) from the checkpoint."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if not self.cfg.resume:
            self.journal.start(0)
            self.events.start()
            return
        state = load_state(self.run_dir)
        if state is None:
            raise RunAborted(f"--resume: {self.run_dir} has no coordinator checkpoint "
                             f"(the run needs --checkpoint-every K)")
        for key, want in (("condition", self.cfg.condition), ("seed", self.cfg.seed), ("modules", self.n)):
            if state[key] != want:
                raise RunAborted(f"--resume: the checkpoint's {key} is {state[key]!r}, this run's {want!r}")
        p = state["episodes_done"]
        try:
            rows = self.journal.start(p)
        except ValueError as exc:
            raise RunAborted(f"--resume: {exc}") from None
        for e, row in enumerate(rows):
            self.dx[e], self.moves[e], self.rounds[e] = float(row[4]), int(row[5]), int(row[6])
        self.rng.bit_generator.state = state["rng"]
        self.lost = {int(i): v for i, v in state["lost"].items()}
        self.live = set(range(self.n)) - set(self.lost)
        self.ever_lost = set(state["ever_lost"])
        self.rejected = Counter(state["rejected"])
        self.late, self.reasks = state["late"], state["reasks"]
        # What happened before episode p stands; a coordinator kill is never done twice.
        self.events.start(lambda ev: ev.get("episode", 0) < p or ev.get("kind") == "kill-coordinator")
        self._done_faults = {k for k, f in enumerate(self.cfg.plan) if (f.episode, f.step) < (p, 0)}
        self._done_faults |= {ev["fault"] for ev in self.events.events
                              if ev.get("kind") == "kill-coordinator" and ev.get("fault") is not None}
        self.first_episode = p
        self._event({"event": "resumed", "episode": p})

    def _event(self, event: dict) -> None:
        event.setdefault("at", time.time())
        self.events.append(event)

    # -- receiving -------------------------------------------------------------
    def _reject(self, reason: str, detail: str = "") -> None:
        self.rejected[reason] += 1
        total = sum(self.rejected.values())
        if total <= LOGGED_REJECTS:
            log.warning("rejected: %s%s (%d so far)", reason, f" ({detail})" if detail else "", total)

    def _decoded(self, payload: bytes) -> m.Message | None:
        """The message in payload, or None after counting it as malformed."""
        try:
            return m.decode(payload)
        except ProtocolError as exc:
            self._reject("malformed message", str(exc))
            return None

    def _poll(self, timeout: float) -> m.Message | None:
        """One valid message from a module, or None (timeout, or an event handled here: a loss, a bad message)."""
        if os.getppid() != self._parent:
            raise RunAborted("the launcher went away")
        event = self.t.recv(max(0.0, timeout))
        if event is None:
            return None
        if isinstance(event, Presence):
            i = self.keys.module_of_token(event.key)
            if i is not None and not event.alive and 0 <= i < self.n:
                self._lose(i, "liveliness")
            return None
        assert isinstance(event, Delivery)
        msg = self._decoded(event.payload)
        if msg is None:
            return None
        i = _sender(msg)
        if i is None or not 0 <= i < self.n:
            self._reject("unknown sender", f"{msg.kind} from {i}")
            return None
        if isinstance(msg, m.Hello):
            if i in self.lost:
                self._hellos[i] = msg.pid
                # It takes part from the next episode's start on.
                self._to(i, m.Neighbours(episode=self._e + (1 if self._started else 0), module=i,
                                         neighbours=[], round=0))
            else:
                self._reject("duplicate", f"Hello from module {i}, which takes part")
            return None
        if i not in self.live:
            self._reject("from a lost module", f"{msg.kind} from module {i}")
            return None
        self._last_heard[i] = time.monotonic()
        return msg

    def _collect(self, what: str, cls, episode: int, expected, step: int | None = None) -> dict[int, m.Message]:
        """One message of type cls for this episode (and step) from every live module in expected.

        A module that does not answer within reply_timeout is lost (and left out of the result)."""
        got: dict[int, m.Message] = {}
        deadline = time.monotonic() + self.cfg.reply_timeout
        want = set(expected) & self.live
        while True:
            want &= self.live
            if want <= got.keys():
                return got
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for i in sorted(want - got.keys()):
                    self._lose(i, "timeout", f"no {what} in {self.cfg.reply_timeout:g} s")
                continue
            msg = self._poll(remaining)
            if msg is None:
                continue
            sender = _sender(msg)
            if (type(msg) is cls and msg.episode == episode and sender in want and sender not in got
                    and (step is None or msg.step == step)):
                got[sender] = msg
            elif isinstance(msg, m.RoundDone) and msg.episode == episode:
                self.late += 1  # a report for a round the clock already closed
            elif getattr(msg, "episode", episode) < episode:
                self._reject("stale", f"{msg.kind} of episode {msg.episode} during {episode}")
            else:
                self._reject("unexpected", f"{msg.kind} while waiting for {what}")

    # -- losing and regaining modules -----------------------------------------------
    def _lose(self, i: int, how: str, detail: str = "") -> None:
        """Module i takes part in nothing from now on; how: 'liveliness', 'timeout' or 'silent'."""
        if i not in self.live:
            return
        self.live.discard(i)
        self.ever_lost.add(i)
        now = time.time()
        info = {"episode": self._e, "step": self._t, "how": how, "detail": detail}
        self.lost[i] = info
        fault = self._injected.pop(i, None)
        event = {"event": "lost", "module": i, **info, "at": now}
        if fault is not None:
            event["fault"], event["seen_ms"] = fault[0], round((now - fault[1]) * 1e3, 1)
        self._event(event)
        log.warning("module %d lost (%s%s) in episode %d, step %d", i, how, f": {detail}" if detail else "",
                    self._e, self._t)
        print(f"lost {i} {how}", file=self.out, flush=True)
        if not self.live:
            raise RunAborted("every module is lost")
        if self._exchange_round is not None:
            self._notify(i)

    def _notify(self, lost: int) -> None:
        """Tell the lost module's neighbours: without it from the round after the open one."""
        clock = self.clock
        running = clock is not None and not clock.done
        after = (clock.open_round if running else self._exchange_round) + 1
        for j, faces in list(self._faces.items()):
            if lost in faces and j in self.live:
                faces = tuple(m.NO_FACE if f == lost else f for f in faces)
                self._faces[j] = faces
                self._to(j, m.Neighbours(episode=self._e, module=j, round=after,
                                         neighbours=[f for f in faces if f != m.NO_FACE]))
        if running:
            self._ticks(clock.lose(lost, time.monotonic()))

    def _await_hello(self, i: int, why: str) -> bool:
        deadline = time.monotonic() + self.cfg.start_timeout
        while i not in self._hellos:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._event({"event": "did not rejoin", "module": i, "episode": self._e, "why": why})
                return False
            msg = self._poll(remaining)
            if msg is not None:
                self._reject("unexpected", f"{msg.kind} between episodes")
        return True

    def _readmit(self) -> None:
        """Lost modules that said Hello since take part again, from this episode."""
        for i in sorted(self._hellos):
            del self._hellos[i]
            if i in self.lost:
                self.live.add(i)
                self._last_heard[i] = time.monotonic()
                info = self.lost.pop(i)
                self._event({"event": "rejoined", "module": i, "episode": self._e,
                             "lost_in_episode": info["episode"]})
                log.info("module %d rejoins in episode %d", i, self._e)

    # -- faults ----------------------------------------------------------------------
    def _due(self, e: int, t: int):
        return [(k, f) for k, f in enumerate(self.cfg.plan)
                if (f.episode, f.step) == (e, t) and k not in self._done_faults]

    def _ask(self, k: int, action: str, module: int) -> float | None:
        done_at, why = self.control.request(k, action, module)
        if done_at is None:
            self._event({"event": "not done", "fault": k, "action": action, "module": module,
                         "episode": self._e, "why": why})
        return done_at

    def _inject(self, e: int, t: int) -> None:
        """The faults planned for episode e, step t (t = T: the episode's end)."""
        for k, f in self._due(e, t):
            self._done_faults.add(k)
            base = {"event": "injected", "fault": k, "kind": f.kind, "module": f.module, "episode": e, "step": t}
            if f.kind == "partition":
                self._event({**base, "group": list(f.group), "until": f.until})
                continue
            if f.kind == "kill-coordinator":
                self._event(base)  # durable before the kill: a resumed run never repeats it
                self._ask(k, "kill-coordinator", -1)
                raise RunAborted("the launcher did not kill the coordinator as planned")
            if f.module not in self.live:
                self._event({**base, "event": "skipped", "why": "the module is already lost"})
                continue
            done_at = self._ask(k, "kill" if f.kind == "kill" else "stop", f.module)
            if done_at is not None:
                self._injected[f.module] = (k, done_at)
                self._event({**base, "at": done_at})

    def _undo(self, e: int) -> None:
        """Restarts, continues and healed partitions due at the start of episode e."""
        for k, f in enumerate(self.cfg.plan):
            if f.until != e or f.kind == "kill-coordinator":
                continue
            if f.kind == "partition":
                self._event({"event": "healed", "fault": k, "episode": e})
                continue
            if f.module not in self.lost:
                continue  # e.g. it was skipped
            action = "restart" if f.kind == "kill" else "cont"
            done_at = self._ask(k, action, f.module)
            if done_at is not None:
                self._event({"event": "restarted" if action == "restart" else "continued", "fault": k,
                             "module": f.module, "episode": e, "at": done_at})
                self._await_hello(f.module, f"after {action}")

    def _cut(self, e: int, t: int) -> frozenset:
        """The modules cut off by a partition active at episode e, step t."""
        cut: set[int] = set()
        for f in self.cfg.plan:
            if f.kind == "partition" and (f.episode, f.step) <= (e, t) and (f.until is None or e < f.until):
                cut |= set(f.group)
        return frozenset(cut)

    # -- sending ---------------------------------------------------------------
    def _broadcast(self, msg: m.Message) -> None:
        self.t.send(self.keys.broadcast, m.encode(msg))

    def _to(self, module: int, msg: m.Message) -> None:
        self.t.send(self._control[module], m.encode(msg))

    def _place(self, lattice: Lattice, e: int, step: int, displacement, first_round: int) -> None:
        self._faces = {}
        for p in placements(lattice, e, step, displacement, self.live, self._cut(e, step)):
            self._faces[p.module] = p.faces
            self.t.send(self._control[p.module], m.encode(p))
        self._exchange_round = first_round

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
        """Run the exchange clock among the live modules to its end; the rounds it used."""
        clock = self.clock
        now = time.monotonic()
        self._last_heard[list(self.live)] = now
        self._ticks(clock.start(e, self.live, now, first_round))
        while not clock.done:
            now = time.monotonic()
            if clock.deadline is not None and now >= clock.deadline:
                self._ticks(clock.poll(now))
                continue
            silent = [i for i in clock.live if now - self._last_heard[i] > self.cfg.reply_timeout]
            for i in silent:
                self._lose(i, "silent", f"nothing for {self.cfg.reply_timeout:g} s in an exchange")
            if silent:
                continue
            quiet = min(self._last_heard[i] for i in clock.live) + self.cfg.reply_timeout
            wait = quiet - now if clock.deadline is None else min(clock.deadline, quiet) - now
            msg = self._poll(wait)
            if msg is None:
                continue
            if isinstance(msg, m.RoundDone) and msg.episode == e:
                self._ticks(clock.handle(msg, time.monotonic()))
            else:
                self._reject("unexpected", f"{msg.kind} during the exchange")
        self._exchange_round = None
        if clock.timeouts:
            self.round_timeouts[e] = self.round_timeouts.get(e, 0) + clock.timeouts
        return clock.rounds

    # -- phases ----------------------------------------------------------------
    def start(self) -> None:
        """Wait for every taking-part module's Hello; answer each with its Neighbours."""
        t0 = time.perf_counter()
        lattice = Lattice(self.cells, self.cfg.scenario.robot.ground)
        # Load the compiled rules now rather than in the first step.
        lattice.observe(0)
        lattice.apply(0, 0)
        seen: set[int] = set()
        deadline = time.monotonic() + self.cfg.start_timeout
        while len(seen) < len(self.live):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RunAborted(f"timed out waiting for Hello from module(s) {sorted(self.live - seen)}")
            event = self.t.recv(remaining)
            if event is None:
                continue
            if isinstance(event, Presence):
                i = self.keys.module_of_token(event.key)
                if i is not None and not event.alive and i in self.live:
                    raise RunAborted(f"module {i} went away before the run started")
                continue
            msg = self._decoded(event.payload)
            if msg is None:
                continue
            if not isinstance(msg, m.Hello) or msg.module not in self.live:
                self._reject("unexpected", f"{msg.kind} before the start")
                continue
            # Answer every Hello: the module repeats it until an answer arrives.
            self._to(msg.module, m.Neighbours(episode=self.first_episode, module=msg.module,
                                              neighbours=lattice.neighbours(msg.module), round=0))
            seen.add(msg.module)
        self.startup_seconds = time.perf_counter() - t0

    def run(self, progress=None) -> None:
        """Play and learn every episode; progress(k) with the episodes done so far."""
        last = time.monotonic()
        k = self.cfg.checkpoint_every
        for e in range(self.first_episode, self.episodes):
            self._episode(e)
            self.journal.append(e, self.alphas[e], self.betas[e], self.dx[e], self.moves[e], self.rounds[e])
            if k and (e + 1) % k == 0:
                save_state(self.run_dir, self._state(e + 1))
            now = time.monotonic()
            if progress is not None and (now - last >= PROGRESS_INTERVAL or e == self.episodes - 1):
                progress(e + 1)
                last = now

    def _episode(self, e: int) -> None:
        t0 = time.perf_counter()
        self._e, self._t, self._started = e, 0, False
        self._undo(e)
        self._readmit()
        lattice = Lattice(self.cells, self.cfg.scenario.robot.ground)
        x0 = lattice.positions[:, 0]
        self._broadcast(m.EpisodeStart(episode=e, alpha=float(self.alphas[e] * self.scale),
                                       beta=float(self.betas[e]), steps=self.steps))
        self._started = True
        moves = 0
        rounds = 0
        x_before = x0
        for t in range(self.steps):
            self._t = t
            self._inject(e, t)
            ts = time.perf_counter()
            order = np.argsort(self.rng.random(self.n), kind="mergesort")
            observations = [lattice.observe(i) if i in self.live else -1 for i in range(self.n)]
            self._broadcast(m.ObserveAll(episode=e, step=t, observations=observations))
            acts = self._collect("Act", m.Act, e, self.live, step=t)
            for i in order.tolist():
                if i not in acts or i not in self.live:
                    continue  # lost: an inert block from now on
                a = acts[i].action
                if not self.synchronous:
                    o = lattice.observe(i)
                    if o != observations[i]:
                        # An earlier move of this step changed what i sees: ask again.
                        self.reasks += 1
                        self._to(i, m.Observe(episode=e, step=t, module=i, observation=o))
                        again = self._collect("Act", m.Act, e, (i,), step=t)
                        if i not in again:
                            continue
                        a = again[i].action
                if lattice.apply(i, a):
                    moves += 1
                if self.actions is not None:
                    self.actions[e, t, i] = a
            self.step_seconds.append(time.perf_counter() - ts)
            if self.per_step:
                x_now = lattice.positions[:, 0]
                self._place(lattice, e, t, x_now - x_before, first_round=t * self.k)
                x_before = x_now
                rounds += self._exchange(e, first_round=t * self.k)
        self._t = self.steps
        rewards = (lattice.positions[:, 0] - x0).astype(np.float64)
        dx = rewards.mean()  # of every module: a lost one is part of the robot's mass
        self.dx[e] = dx
        self.moves[e] = moves
        if self.clock is not None:
            self._place(lattice, e, self.steps, np.zeros(self.n, dtype=np.int64), first_round=0)
        for i in sorted(self.live):
            self._to(i, m.EpisodeEnd(episode=e, module=i, reward=float(rewards[i]), mean_reward=float(dx)))
        self._inject(e, self.steps)
        if self.cfg.condition == "central":
            self._central(e, float(dx))
        elif self.clock is not None and not self.per_step:
            rounds = self._exchange(e)
        self._exchange_round = None
        self.rounds[e] = rounds
        self._collect("UpdateDone", m.UpdateDone, e, self.live)
        self.episode_seconds.append(time.perf_counter() - t0)

    def _central(self, e: int, dx: float) -> None:
        """Sum the live modules' counters and send the total back (the central oracle)."""
        shares = self._collect("ExperienceShare", m.ExperienceShare, e, self.live)
        total = np.zeros(experience.TABLE_SHAPE)
        for i in sorted(shares):
            total += experience.decode(shares[i].experience)
        self._broadcast(m.ExperienceShare(episode=e, round=0, sender=COORDINATOR_ID, reward=dx,
                                          experience=experience.encode(total, TOTAL_SCHEME)))

    def finish(self) -> RunResult:
        """Shut the modules down, gather their theta and write the run's files."""
        self._broadcast(m.Shutdown(reason="run complete"))
        left: set[int] = set()
        deadline = time.monotonic() + self.cfg.reply_timeout
        while not self.live <= left:
            remaining = deadline - time.monotonic()
            event = self.t.recv(remaining) if remaining > 0 else None
            if event is None:
                raise RunAborted(f"module(s) {sorted(self.live - left)} did not say Bye")
            if isinstance(event, Presence):
                i = self.keys.module_of_token(event.key)
                if i is not None and not event.alive:
                    left.add(i)  # gone: its theta file tells whether it was saved
                continue
            msg = self._decoded(event.payload)
            if msg is None:
                continue
            if isinstance(msg, m.Bye) and 0 <= msg.module < self.n:
                left.add(msg.module)
        return self._write()

    def _write(self) -> RunResult:
        run_dir = self.run_dir
        thetas, notes = [], {}
        for i in range(self.n):
            ckpt = checkpoint.load(run_dir, i)
            if i in self.live and (ckpt is None or ckpt.episodes_done != self.episodes):
                raise RunAborted(f"module {i} did not save its theta after {self.episodes} episodes "
                                 f"({checkpoint.theta_path(run_dir, i)})")
            # A lost module's theta is its last checkpoint's (zero if it never saved one).
            thetas.append(np.zeros(experience.TABLE_SHAPE) if ckpt is None else ckpt.theta)
            notes[i] = {} if ckpt is None else {**ckpt.counters, "episodes_done": ckpt.episodes_done,
                                                "origin": ckpt.origin}
        if self.cfg.condition == "central":
            # Modules that were ever lost missed updates of the shared theta: their copies differ.
            steady = [i for i in range(self.n) if i not in self.ever_lost]
            if not steady:
                raise RunAborted("central: every module was lost at some point; no copy of the shared theta is whole")
            if any(not np.array_equal(thetas[steady[0]], thetas[i]) for i in steady[1:]):
                raise RunAborted("central: the modules' copies of the shared theta differ")
            theta = thetas[steady[0]]
        else:
            theta = np.stack(thetas)
        result = RunResult(dx=self.dx, alpha=self.alphas, beta=self.betas, moves=self.moves,
                           rounds=self.rounds, theta=theta, actions=self.actions)
        if self.actions is not None:
            files.save_array(run_dir / ACTIONS_FILE, self.actions)
        files.atomic_write_bytes(run_dir / TIMING_FILE, (json.dumps(self.timing(notes), indent=2) + "\n").encode())
        files.atomic_write_bytes(run_dir / FAULTS_FILE, (json.dumps(self.faults(notes), indent=2) + "\n").encode())
        results.write_run(self.cfg.out, self.cfg.run, result)
        return result

    def faults(self, notes: dict) -> dict:
        """The plan, what happened (faults.json) and the injected impairment's counts."""
        impair = {str(i): n["impairment"] for i, n in notes.items() if "impairment" in n}
        return {"plan": [f.to_dict() for f in self.cfg.plan], "events": self.events.events,
                "lost_at_end": sorted(self.lost), "impairment": impair,
                "round_timeouts": {str(e): n for e, n in sorted(self.round_timeouts.items())},
                "origins": {str(i): n["origin"] for i, n in notes.items() if n.get("origin")}}

    def timing(self, notes: dict | None = None) -> dict:
        """What the run's clock measured (written to timing.json)."""
        steps = np.asarray(self.step_seconds) * 1e3
        eps = np.asarray(self.episode_seconds) * 1e3
        mine = self.rejected + getattr(self.t, "rejected", Counter())  # the transport's: envelopes that did not open
        rejected = {"coordinator": dict(sorted(mine.items()))}
        for i, n in sorted((notes or {}).items()):
            rejected[f"module-{i}"] = n.get("rejected", {})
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
            "rejected_messages": sum(mine.values()),
            "rejected": rejected,
            "late_round_reports": self.late,
            "resumed_at": self.first_episode if self.cfg.resume else None,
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
    p.add_argument("--reply-timeout", type=float, default=5.0, metavar="SECONDS",
                   help="a module that takes longer to answer is lost (default: 5)")
    p.add_argument("--round-timeout", type=float, default=1.0, metavar="SECONDS",
                   help="an exchange round closes after this long without every report (default: 1)")
    p.add_argument("--flood-period", type=float, default=ClockTiming().flood_period, metavar="SECONDS",
                   help=f"flood-id: length of one flooding round (default: {ClockTiming().flood_period})")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="K",
                   help="write the coordinator's checkpoint every K episodes, as the modules do (default: never)")
    p.add_argument("--resume", action="store_true", help="continue the run in DIR/run-<r>/ from its checkpoint")
    p.add_argument("--fault-control", action="store_true",
                   help="carry out the scenario's kill/hang faults through the launcher (requests on stdout, answers on stdin)")


def _open(args, keys: Keys, seal: Seal) -> tuple[ZenohTransport, list[str]]:
    """The coordinator's transport; a listen endpoint ending in :0 gets a free port (retried if taken)."""
    listen = args.listen if args.listen is not None else ([] if args.zenoh_config else [LOOPBACK_ANY_PORT])
    for attempt in range(5):
        chosen = [free_loopback_endpoint() if e == LOOPBACK_ANY_PORT else e for e in listen]
        options = ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect), listen=tuple(chosen))
        try:
            return ZenohTransport(options, keys.coordinator_inbox, watch=keys.module_tokens,
                                  token=keys.coordinator_token, seal=seal), chosen
        except ConnectionError:
            if LOOPBACK_ANY_PORT not in listen or attempt == 4:
                raise
    raise AssertionError("unreachable")


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.runtime.zenoh_coordinator",
                                description="The coordinator process of a dgaps run over zenoh.")
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s coordinator: %(message)s")
    signal.signal(signal.SIGTERM, _terminate)
    try:
        check_run_id(args.run_id)
        scenario = load(args.scenario)
        sc = scenario
        plan = fault_plan.plan(sc.faults, args.seed, args.run, sc.robot.modules, sc.episode.episodes, sc.episode.steps)
        cfg = CoordinatorConfig(
            run_id=args.run_id, scenario=scenario, condition=args.condition, seed=args.seed,
            run=args.run, out=args.out, record_actions=args.record_actions,
            start_timeout=args.start_timeout, reply_timeout=args.reply_timeout,
            clock=ClockTiming(round_timeout=args.round_timeout, flood_period=args.flood_period),
            checkpoint_every=args.checkpoint_every, resume=args.resume, plan=tuple(plan))
        control = FaultControl(sys.stdout, sys.stdin.fileno(), args.start_timeout) if args.fault_control else None
        keys = Keys(args.run_id)
        key, authenticated = run_key(args.run_id)
        if not authenticated:
            log.warning("DGAPS_RUN_KEY is not set: messages are checked for the run id but not authenticated")
        coordinator = Coordinator(cfg, None, control)
    except (ValueError, ConnectionError) as exc:
        log.error("%s", exc)
        return 2
    try:
        coordinator.prepare()
    except RunAborted as exc:
        log.error("%s", exc)
        return 2
    try:
        transport, listening = _open(args, keys, Seal(args.run_id, key))
    except (ValueError, ConnectionError) as exc:
        log.error("%s", exc)
        return 2
    coordinator.t = transport
    finished = False
    try:
        for e in listening:
            print(f"listening {e}", flush=True)
        if cfg.resume:
            print(f"resume {coordinator.first_episode}", flush=True)
        print("expect " + " ".join(map(str, sorted(coordinator.live))), flush=True)
        print("joined", flush=True)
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
