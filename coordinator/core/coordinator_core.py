"""The coordinator of a distributed run, sans-IO: physics, clock, rewards, losses; no learning.

Core objects: ``CoordinatorConfig`` (what one run's coordinator is told),
``CoordinatorCore`` (``start(now, wall)`` then ``handle(event, now)``, each
returning a list of effects; ``deadline``, ``done``; ``resume``, ``state``
and ``result`` for checkpoints and the run's files), ``Membership`` (who
takes part), the phases of a run (``hellos``, ``episode``, ``finish``) are in
``coordinator.core.phases``. Events and effects are the
values of ``coordinator.core.effects``; the core never reads a clock, a
socket, a file, the environment or stdout: ``now`` comes with every event,
on a clock that only moves forward (the driver's ``time.monotonic``, so
that a step of the wall clock neither fires nor holds back a timeout);
the wall clock's time at the start dates the events it records. Sending, printing, logging and writing are effects its driver carries
out (``coordinator.core.zenoh_coordinator`` over zenoh,
``coordinator.simulation.memory_stack`` in memory). ``deadline`` says when the
driver must call ``handle(Timer(), now)`` if nothing arrives before.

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
  changed observation (docs/explanation/runtime.md).

Per episode: ``EpisodeStart`` (alpha, beta, T; alpha multiplied by
alpha_scale where the condition's row in ``scenarios.conditions`` says
``scaled``), the steps, ``EpisodeEnd`` to every module (its R_i = x_i(T) -
x_i(0) and dx), the condition's end of episode, then every module's
``UpdateDone``. Ends of episode: central (exchange ``central``) sums the
modules' counters and sends the total back; the module exchanges get a
``Placement`` per module (faces, cell parity) before the ``EpisodeEnd`` and
then the exchange clock (``coordinator.core.exchange_clock``) runs:
``RoundTick``s against the modules' ``RoundDone``s and the clock's
deadlines; the modules exchange among themselves. agree-step (``every
step``) instead runs the clock for k rounds after every time step, after a
per-step Placement that carries each module's displacement in the step. At
the end: ``Shutdown`` and every module's ``Bye``.

Faults (docs/explanation/faults.md): the core is the failure detector. A module whose
liveliness goes (``ModuleGone``), or that does not answer an expected
message within ``reply_timeout`` (during an exchange: that sends nothing for
that long), is lost: from then on an inert block that occupies its cell, is
asked nothing, is nobody's face and learns nothing. A loss during an
exchange is taken out of the clock, and its neighbours get a loss notice
(``Neighbours`` of the running episode) that takes effect from the next
round. A lost module that says Hello again rejoins at the next episode's
start; under central it first gets, as ``SharedUpdate``s, the updates of
the shared theta it missed (its Hello says how many it has), so that it acts
on the current shared policy. The fault plan (``coordinator.faults.fault_plan.FaultScript``) is
executed at its episode and step: partitions in the Placements, the rest
asked of the launcher (``AskLauncher``, answered by a ``LauncherAnswer``).
Every completed episode gives a ``Row``, every ``checkpoint_every`` episodes a
``SaveState``, and ``resume`` takes such a state back.

The driving is written as one generator (``_life``) that yields the deadline
it waits for and receives the next event: the phases read top to bottom as
the protocol runs, and each wait is explicit.
"""

import logging
from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np

from coordinator.engine.local import RunResult
from coordinator.physics.lattice import initial_cells
from coordinator.core.effects import (
    Broadcast, Effect, Event, Log, Record, Row, RunAborted, SaveState, Say, Send, Timer, Wait)
from coordinator.core.exchange_clock import ClockTiming, ExchangeClock, clock_for, parameter_clock_for
from coordinator.faults.fault_plan import FaultScript
from coordinator.core.phases import episode, finish, hellos
from coordinator.core.tally import Tally
from module_node.gaps import Schedule
from protocol import messages as m
from protocol.constants import REPLY_TIMEOUT, START_TIMEOUT
from protocol.errors import MisuseError
from protocol.streams import coordinator_stream
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario

PROGRESS_INTERVAL = 0.25
"""Seconds between progress lines."""
CATCH_UP_EPISODES = 100
"""Central: the newest episodes whose shared updates are kept for modules that rejoin (each about 20 KB with its decoded table)."""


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
    record_actions: bool = False
    """Keep the actions (episodes x T x N int8, -1 where a module took no decision)."""
    start_timeout: float = START_TIMEOUT
    """Seconds to wait for every module's Hello (and for a restarted module's)."""
    reply_timeout: float = REPLY_TIMEOUT
    """Seconds a module may take to answer (or, during an exchange, stay silent) before it counts as lost."""
    clock: ClockTiming = ClockTiming()
    """The exchange clock's timeouts (a round times out only when a module fails to report)."""
    checkpoint_every: int = 0
    """Checkpoint the coordinator's state every K episodes, as the modules do (0: never; no resume)."""
    catch_up_episodes: int = CATCH_UP_EPISODES
    """Central: a module that rejoins is caught up only if it missed at most this many of the last episodes."""
    resume: bool = False
    """Continue the run from its checkpoint (``CoordinatorCore.resume``)."""
    plan: tuple = field(default_factory=tuple)
    """The run's resolved faults (coordinator.faults.fault_plan.PlannedFault), executed at their episode and step."""
    watch: bool = False
    """Give out a ``Frame`` at every episode's start and after every step, for a watcher (nothing else changes)."""


class Membership:
    """Who takes part: the live modules, the lost ones (how and when), Hellos of lost ones since."""

    def __init__(self, n: int):
        self.n = n
        self.live: set[int] = set(range(n))
        self.lost: dict[int, dict] = {}
        """Lost module -> how and when it was lost."""
        self.behind: set[int] = set()
        """Modules whose copy of a shared theta (central) missed updates: lost, and not caught up since."""
        self.hellos: dict[int, m.Hello] = {}
        """Lost module -> its Hello since the loss."""

    def lose(self, i: int, info: dict) -> None:
        self.live.discard(i)
        self.behind.add(i)
        self.lost[i] = info

    def readmit(self) -> list[tuple[int, dict, m.Hello]]:
        """Lost modules that said Hello since take part again: (id, how it was lost, its Hello) each."""
        back = []
        for i in sorted(self.hellos):
            hello = self.hellos.pop(i)
            if i in self.lost:
                self.live.add(i)
                back.append((i, self.lost.pop(i), hello))
        return back

    def state(self) -> dict:
        return {"lost": {str(i): v for i, v in self.lost.items()}, "behind": sorted(self.behind)}

    def restore(self, state: dict) -> None:
        self.lost = {int(i): v for i, v in state["lost"].items()}
        self.live = set(range(self.n)) - set(self.lost)
        self.behind = set(state["behind"])


class CoordinatorCore:
    """One learning run's physics and clock; `launcher`: a launcher can act on processes."""

    def __init__(self, cfg: CoordinatorConfig, *, launcher: bool = False):
        if cfg.condition not in CONDITIONS:
            raise ValueError(f"unknown condition {cfg.condition!r}")
        self.faults = FaultScript(cfg.plan)
        if not launcher and self.faults.needs_launcher:
            raise ValueError("kill, hang and kill-coordinator faults need the launcher (dgaps run)")
        self.cfg = cfg
        self.rule = CONDITIONS[cfg.condition]
        sc = cfg.scenario
        self.n, self.steps, self.episodes = sc.robot.modules, sc.episode.steps, sc.episode.episodes
        self.synchronous = sc.episode.schedule == "synchronous"
        self.cells = initial_cells(self.n, sc.robot.width)
        lr = sc.learning
        self.alphas = Schedule(lr.alpha_start, lr.alpha_end, lr.alpha_decay).values(0, self.episodes)
        self.betas = Schedule(lr.beta_start, lr.beta_end, lr.beta_decay).values(0, self.episodes)
        self.scale = lr.alpha_scale if self.rule.scaled else 1.0
        self.rng = coordinator_stream(cfg.seed, cfg.run)
        self.clock = clock_for(cfg.condition, sc.agreement, cfg.clock)
        self.parameter_clock = parameter_clock_for(cfg.condition, sc.agreement, cfg.clock)
        self.running_clock: ExchangeClock | None = None
        """The clock whose exchange runs now (a loss notice is about its rounds)."""
        self.per_step = self.rule.when == "every step"
        self.k = sc.agreement.step_exchanges
        self.tally = Tally(self.episodes, self.steps, self.n, cfg.record_actions)
        self.members = Membership(self.n)
        self.shared_updates: dict[int, m.SharedUpdate] = {}
        """central: every episode's update of the shared theta since this coordinator began (for catch-ups)."""
        self.events: list[dict] = []
        """The fault events so far (also given out as Record effects)."""
        self.first_episode = 0
        self.now = 0.0
        """The time of the latest event, on the driver's monotonic clock (every deadline is on it)."""
        self._wall = 0.0  # the wall clock's time minus the monotonic clock's, at the start
        self.idle = False
        """The latest event was a Timer: the driver had nothing queued. Only then is a time-out real: after a
        stall of the driver's process the messages waiting in its queue come first (a module they are from
        was not silent)."""
        self.episode = 0
        self.step = 0
        """Where the run is: the episode and its step (T: its end)."""
        self.started = False  # the episode's EpisodeStart is out
        self.injected: dict[int, tuple[int, float]] = {}  # module -> (fault index, when it was done)
        self.last_heard = np.zeros(self.n)
        self.faces: dict[int, list[int]] = {}  # the faces each module was last told
        self.exchange_round: int | None = None  # first round of the exchange whose faces were told
        self._out: list[Effect] = []
        self._life_left: Generator | None = None
        self._deadline: float | None = None
        self._last_progress = 0.0
        self.done = False
        """The run is over: every module said Bye (``result`` may be called)."""

    # -- driving ----------------------------------------------------------------------
    def start(self, now: float, wall: float | None = None) -> list[Effect]:
        """Begin at `now`, the wall clock's `wall` (None: stamps on the driver's clock): wait for the Hellos,
        then play every episode as events come."""
        self.now = self._last_progress = now
        self._wall = 0.0 if wall is None else wall - now
        self._life_left = self._life()
        self._deadline = next(self._life_left)
        return self._flush()

    def handle(self, event: Event, now: float) -> list[Effect]:
        """One event at time `now`; the effects to carry out, in order. RunAborted if the run cannot go on."""
        if self._life_left is None or self.done:
            raise MisuseError("the core is not running (start it first; a finished run takes no events)")
        self.now = max(self.now, now)
        self.idle = isinstance(event, Timer)
        try:
            self._deadline = self._life_left.send(event)
        except StopIteration:
            self.done, self._deadline = True, None
        return self._flush()

    def stamp(self) -> float:
        """The wall-clock time of the latest event: the start's, plus the monotonic time since (events' "at")."""
        return self.now + self._wall

    @property
    def deadline(self) -> float | None:
        """When to call ``handle(Timer(), now)`` if nothing arrives before (None: wait for an event)."""
        return self._deadline

    def _flush(self) -> list[Effect]:
        out, self._out = self._out, []
        return out

    # -- checkpoints ------------------------------------------------------------------
    def state(self, episodes_done: int) -> dict:
        """The checkpoint after `episodes_done` episodes (what ``resume`` takes)."""
        c = self.cfg
        return {"version": 1, "run_id": c.run_id, "condition": c.condition, "seed": c.seed, "run": c.run,
                "modules": self.n, "episodes_done": episodes_done, "rng": self.rng.bit_generator.state,
                **self.members.state(), **self.tally.counters()}

    def check_resume(self, state: dict) -> int:
        """The episodes a checkpoint covers; RunAborted if it is another run's."""
        for key, want in (("condition", self.cfg.condition), ("seed", self.cfg.seed), ("modules", self.n)):
            if state[key] != want:
                raise RunAborted(f"--resume: the checkpoint's {key} is {state[key]!r}, this run's {want!r}")
        return state["episodes_done"]

    @staticmethod
    def kept_event(episodes_done: int):
        """Which events of the old log a resume keeps: what happened before its first episode, and a coordinator kill."""
        return lambda ev: ev.get("episode", 0) < episodes_done or ev.get("kind") == "kill-coordinator"

    def resume(self, state: dict, rows: list[list[str]], events: list[dict]) -> list[Effect]:
        """Continue from a checkpoint, the journal's first rows and the kept events (before ``start``)."""
        p = self.check_resume(state)
        self.tally.restore(state, rows)
        self.rng.bit_generator.state = state["rng"]
        self.members.restore(state)
        self.events = list(events)
        self.faults.resume(p, self.events)
        self.first_episode = p
        self.record({"event": "resumed", "episode": p})
        return self._flush()

    def result(self, thetas: list[np.ndarray]) -> RunResult:
        """The run's result from every module's final theta (a lost one's: its last saved)."""
        if self.rule.shared:
            # Modules lost and not caught up since missed updates of the shared theta: their copies differ.
            steady = [i for i in range(self.n) if i not in self.members.behind]
            if not steady:
                raise RunAborted("central: every module was lost at some point; no copy of the shared theta is whole")
            if any(not np.array_equal(thetas[steady[0]], thetas[i]) for i in steady[1:]):
                raise RunAborted("central: the modules' copies of the shared theta differ")
            theta = thetas[steady[0]]
        else:
            theta = np.stack(thetas)
        t = self.tally
        return RunResult(dx=t.dx, alpha=self.alphas, beta=self.betas, moves=t.moves, rounds=t.rounds,
                         theta=theta, actions=t.actions)

    def timing(self, transport_rejected=None, notes: dict | None = None) -> dict:
        """What the run's clock measured (timing.json)."""
        return self.tally.timing(schedule=self.cfg.scenario.episode.schedule, condition=self.cfg.condition,
                                 resumed_at=self.first_episode if self.cfg.resume else None,
                                 transport_rejected=transport_rejected, notes=notes)

    def fault_report(self, notes: dict) -> dict:
        """The plan, what happened (faults.json) and the modules' injected impairment."""
        return self.faults.report(self.events, sorted(self.members.lost), self.tally.round_timeouts, notes)

    # -- effects ------------------------------------------------------------------------
    def send(self, module: int, msg: m.Message) -> None:
        self._out.append(Send(module, msg))

    def broadcast(self, msg: m.Message) -> None:
        self._out.append(Broadcast(msg))

    def ticks(self, outbox) -> None:
        """Send the clock's ticks: one broadcast when every module gets the same one."""
        if not outbox:
            return
        if len({msg for _, msg in outbox}) == 1 and len(outbox) == self.n:
            self.broadcast(outbox[0][1])
            return
        for i, msg in outbox:
            self.send(i, msg)

    def log(self, level: int, text: str) -> None:
        self._out.append(Log(level, text))

    def record(self, event: dict) -> None:
        event.setdefault("at", self.stamp())
        self.events.append(event)
        self._out.append(Record(event))

    def reject(self, reason: str, detail: str = "") -> None:
        if self.tally.reject(reason):
            total = sum(self.tally.rejected.values())
            self.log(logging.WARNING, f"rejected: {reason}{f' ({detail})' if detail else ''} ({total} so far)")

    # -- the run ------------------------------------------------------------------------
    def _life(self) -> Wait:
        yield from hellos(self)
        self._out.append(Say("ready"))
        for e in range(self.first_episode, self.episodes):
            yield from episode(self, e)
            t = self.tally
            self._out.append(Row(e, float(self.alphas[e]), float(self.betas[e]), float(t.dx[e]),
                                 int(t.moves[e]), int(t.rounds[e])))
            k = self.cfg.checkpoint_every
            if k and (e + 1) % k == 0:
                self._out.append(SaveState(self.state(e + 1)))
            if self.now - self._last_progress >= PROGRESS_INTERVAL or e == self.episodes - 1:
                self._out.append(Say(f"progress {e + 1}"))
                self._last_progress = self.now
        yield from finish(self)

    # -- losing modules -------------------------------------------------------------------
    def timed_out(self, deadline: float) -> bool:
        """A wait for `deadline` is over: it has passed and the driver had nothing queued (``idle``)."""
        return self.idle and self.now >= deadline

    def lose(self, i: int, how: str, detail: str = "") -> None:
        """Module i takes part in nothing from now on; how: 'liveliness', 'timeout' or 'silent'."""
        if i not in self.members.live:
            return
        info = {"episode": self.episode, "step": self.step, "how": how, "detail": detail}
        self.members.lose(i, info)
        fault = self.injected.pop(i, None)
        event = {"event": "lost", "module": i, **info, "at": self.stamp()}
        if fault is not None:  # the launcher's answer is on its wall clock
            event["fault"], event["seen_ms"] = fault[0], round((self.stamp() - fault[1]) * 1e3, 1)
        self.record(event)
        self.log(logging.WARNING, f"module {i} lost ({how}{f': {detail}' if detail else ''}) "
                                   f"in episode {self.episode}, step {self.step}")
        self._out.append(Say(f"lost {i} {how}"))
        if not self.members.live:
            raise RunAborted("every module is lost")
        if self.exchange_round is not None:
            self._notify(i)

    def _notify(self, lost: int) -> None:
        """Tell the lost module's neighbours: without it from the round after the open one."""
        clock = self.running_clock
        running = clock is not None and not clock.done
        after = (clock.open_round if running else self.exchange_round) + 1
        for j, faces in list(self.faces.items()):
            if lost in faces and j in self.members.live:
                faces = [m.NO_FACE if f == lost else f for f in faces]
                self.faces[j] = faces
                self.send(j, m.Neighbours(episode=self.episode, module=j, round=after,
                                         neighbours=[f for f in faces if f != m.NO_FACE]))
        if running:
            self.ticks(clock.lose(lost, self.now))
