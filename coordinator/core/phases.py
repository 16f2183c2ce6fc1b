"""The phases of a distributed run, as the coordinator's core plays them: start, episodes, steps, exchanges, end.

Core objects: ``hellos`` (wait for every module's Hello), ``episode`` (one
episode: faults undone and due, the steps, the end of episode, every
UpdateDone), ``finish`` (Shutdown, every Bye), the waits they are made of
(``poll``: the next valid message, ``collect``: one reply from each module,
``ask``: the launcher's answer) and ``placements`` (the Placement of every
live module). Each phase is a generator over a
``coordinator.core.coordinator_core.CoordinatorCore``: it yields the
deadline it waits for and receives the next event (``effects.Wait``), and
sends by appending effects to the core; the core's docstring says what each
phase does in the protocol. Nothing here reads a clock or does I/O.
"""

import logging

import numpy as np

from coordinator.physics.lattice import Lattice
from coordinator.core.effects import (
    AskLauncher, Frame, LauncherAnswer, ModuleGone, Received, RunAborted, Timer, Wait)
from module_node.exchange import PARAMETER_ROUND
from protocol import experience
from protocol.experience import Payload
from protocol import messages as m
from protocol.errors import MisuseError

_FACES = ((0, 1), (1, 0), (0, -1), (-1, 0))  # N, E, S, W
TOTAL_SCHEME = "sparse"
"""Encoding of central's summed counters sent back to the modules."""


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
        m.Placement(episode=episode, step=step, module=i,
                    faces=[face(i, at.get((x + dx, y + dy))) for dx, dy in _FACES],
                    parity=[x & 1, y & 1], displacement=int(displacement[i]))
        for i in members
        for x, y in (pos[i],)
    ]


# -- waiting ----------------------------------------------------------------------------
def _sender(msg) -> int | None:
    return getattr(msg, "module", getattr(msg, "sender", None))


def poll(core, deadline: float | None) -> Wait:
    """One valid message from a live module, or None (the deadline passed, or an event handled here)."""
    event = yield deadline
    if isinstance(event, Timer):
        return None
    if isinstance(event, ModuleGone):
        if 0 <= event.module < core.n:
            core.lose(event.module, "liveliness")
        return None
    if not isinstance(event, Received):
        raise MisuseError(f"{type(event).__name__} while no launcher answer is awaited")
    msg = event.message
    i = _sender(msg)
    if i is None or not 0 <= i < core.n:
        core.reject("unknown sender", f"{msg.kind} from {i}")
        return None
    if isinstance(msg, m.Hello):
        if i in core.members.lost:
            core.members.hellos[i] = msg
            # It takes part from the next episode's start on.
            core.send(i, m.Neighbours(episode=core.episode + (1 if core.started else 0), module=i,
                                     neighbours=[], round=0))
        else:
            core.reject("duplicate", f"Hello from module {i}, which takes part")
        return None
    if i not in core.members.live:
        core.reject("from a lost module", f"{msg.kind} from module {i}")
        return None
    core.last_heard[i] = core.now
    return msg

def collect(core, what: str, cls, episode: int, expected, step: int | None = None, got=None) -> Wait:
    """One message of type cls for this episode (and step) from every live module in expected.

    ``got``: the ones that came already (kept by an exchange). A module that
    does not answer within reply_timeout is lost (and left out of the result)."""
    got: dict[int, m.Message] = {} if got is None else got
    deadline = core.now + core.cfg.reply_timeout
    want = set(expected) & core.members.live
    while True:
        want &= core.members.live
        if want <= got.keys():
            return got
        if core.timed_out(deadline):
            for i in sorted(want - got.keys()):
                core.lose(i, "timeout", f"no {what} in {core.cfg.reply_timeout:g} s")
            continue
        msg = yield from poll(core, deadline)
        if msg is None:
            continue
        sender = _sender(msg)
        if (type(msg) is cls and msg.episode == episode and sender in want and sender not in got
                and (step is None or msg.step == step)):
            got[sender] = msg
        elif isinstance(msg, m.RoundDone) and msg.episode == episode:
            core.tally.late += 1  # a report for a round the clock already closed
        elif getattr(msg, "episode", episode) < episode:
            core.reject("stale", f"{msg.kind} of episode {msg.episode} during {episode}")
        else:
            core.reject("unexpected", f"{msg.kind} while waiting for {what}")

def ask(core, index: int, action: str, module: int) -> Wait:
    """Ask the launcher to act; the time it was done, or None (recorded as not done)."""
    core._out.append(AskLauncher(index, action, module))
    answer = yield None
    if not isinstance(answer, LauncherAnswer) or answer.index != index:
        raise MisuseError(f"the driver must answer AskLauncher {index} first, got {answer!r}")
    if answer.done_at is None:
        core.record({"event": "not done", "fault": index, "action": action, "module": module,
                      "episode": core.episode, "why": answer.why})
    return answer.done_at


# -- start and end ---------------------------------------------------------------------
def hellos(core) -> Wait:
    """Wait for every taking-part module's Hello; answer each with its Neighbours."""
    t0 = core.now
    lattice = Lattice(core.cells, core.cfg.scenario.robot.ground)
    # Load the compiled rules now rather than in the first step.
    lattice.observe(0)
    lattice.apply(0, 0)
    live = core.members.live
    seen: set[int] = set()
    deadline = core.now + core.cfg.start_timeout
    while len(seen) < len(live):
        if core.now >= deadline:
            raise RunAborted(f"timed out waiting for Hello from module(s) {sorted(live - seen)}")
        event = yield deadline
        if isinstance(event, ModuleGone) and event.module in live:
            raise RunAborted(f"module {event.module} went away before the run started")
        if not isinstance(event, Received):
            continue
        msg = event.message
        if not isinstance(msg, m.Hello) or msg.module not in live:
            core.reject("unexpected", f"{msg.kind} before the start")
            continue
        # Answer every Hello: the module repeats it until an answer arrives.
        core.send(msg.module, m.Neighbours(episode=core.first_episode, module=msg.module,
                                          neighbours=lattice.neighbours(msg.module), round=0))
        seen.add(msg.module)
    core.tally.startup_seconds = core.now - t0


def finish(core) -> Wait:
    """Shut the modules down and wait for every live one's Bye (or its going)."""
    core.broadcast(m.Shutdown(reason="run complete"))
    left: set[int] = set()
    deadline = core.now + core.cfg.reply_timeout
    while not core.members.live <= left:
        if core.timed_out(deadline):
            raise RunAborted(f"module(s) {sorted(core.members.live - left)} did not say Bye")
        event = yield deadline
        if isinstance(event, ModuleGone):
            left.add(event.module)  # gone: its theta file tells whether it was saved
        elif isinstance(event, Received) and isinstance(event.message, m.Bye) and 0 <= event.message.module < core.n:
            left.add(event.message.module)


# -- one episode -------------------------------------------------------------------------
def episode(core, e: int) -> Wait:
    """Play and learn episode e."""
    t0 = core.now
    core.episode, core.step, core.started = e, 0, False
    yield from _undo(core, e)
    _readmit(core)
    lattice = Lattice(core.cells, core.cfg.scenario.robot.ground)
    x0 = lattice.positions[:, 0]
    core.broadcast(m.EpisodeStart(episode=e, alpha=float(core.alphas[e] * core.scale),
                                   beta=float(core.betas[e]), steps=core.steps))
    core.started = True
    moves = rounds = 0
    x_before = x0
    _frame(core, lattice, e, 0)
    for t in range(core.steps):
        core.step = t
        yield from _inject(core, e, t)
        moves += yield from _play_step(core, lattice, e, t)
        _frame(core, lattice, e, t + 1)
        if core.per_step:
            x_now = lattice.positions[:, 0]
            _place(core, lattice, e, t, x_now - x_before, first_round=t * core.k)
            x_before = x_now
            rounds += yield from _exchange(core, e, first_round=t * core.k)
    core.step = core.steps
    rewards = (lattice.positions[:, 0] - x0).astype(np.float64)
    dx = rewards.mean()  # of every module: a lost one is part of the robot's mass
    core.tally.dx[e], core.tally.moves[e] = dx, moves
    if core.clock is not None or core.parameter_clock is not None:
        _place(core, lattice, e, core.steps, np.zeros(core.n, dtype=np.int64), first_round=0)
    for i in sorted(core.members.live):
        core.send(i, m.EpisodeEnd(episode=e, module=i, reward=float(rewards[i]), mean_reward=float(dx)))
    yield from _inject(core, e, core.steps)
    if core.rule.exchange == "central":
        yield from _central(core, e, float(dx))
    elif core.clock is not None and not core.per_step:
        rounds = yield from _exchange(core, e)
    updated: dict[int, m.UpdateDone] = {}  # a module is done when its last parameter round is
    if core.parameter_clock is not None:
        rounds += yield from _exchange(core, e, PARAMETER_ROUND, core.parameter_clock, updated)
    core.exchange_round = None
    core.tally.rounds[e] = rounds
    yield from collect(core, "UpdateDone", m.UpdateDone, e, core.members.live, got=updated)
    core.tally.episode_seconds.add(core.now - t0)


def _frame(core, lattice: Lattice, e: int, t: int) -> None:
    if core.cfg.watch:
        core._out.append(Frame(e, t, lattice.positions, core.stamp()))


def _play_step(core, lattice: Lattice, e: int, t: int) -> Wait:
    """One time step under the scenario's schedule; the moves made."""
    ts = core.now
    live = core.members.live
    order = np.argsort(core.rng.random(core.n), kind="mergesort")
    observations = [lattice.observe(i) if i in live else -1 for i in range(core.n)]
    core.broadcast(m.ObserveAll(episode=e, step=t, observations=observations))
    acts = yield from collect(core, "Act", m.Act, e, live, step=t)
    moves = 0
    for i in order.tolist():
        if i not in acts or i not in live:
            continue  # lost: an inert block from now on
        a = acts[i].action
        if not core.synchronous:
            o = lattice.observe(i)
            if o != observations[i]:
                # An earlier move of this step changed what i sees: ask again.
                core.tally.reasks += 1
                core.send(i, m.Observe(episode=e, step=t, module=i, observation=o))
                again = yield from collect(core, "Act", m.Act, e, (i,), step=t)
                if i not in again:
                    continue
                a = again[i].action
        if lattice.apply(i, a):
            moves += 1
        if core.tally.actions is not None:
            core.tally.actions[e, t, i] = a
    core.tally.step_seconds.add(core.now - ts)
    return moves


def _central(core, e: int, dx: float) -> Wait:
    """Sum the live modules' counters and send the total back (the central oracle)."""
    shares = yield from collect(core, "ExperienceShare", m.ExperienceShare, e, core.members.live)
    total = np.zeros(experience.TABLE_SHAPE)
    for i in sorted(shares):
        total += m.experience_of(shares[i])
    payload = Payload.of(total, TOTAL_SCHEME)
    core.broadcast(m.ExperienceShare(episode=e, round=0, sender=m.COORDINATOR_ID, reward=dx, experience=payload))
    core.shared_updates[e] = m.SharedUpdate(episode=e, alpha=float(core.alphas[e] * core.scale),
                                            beta=float(core.betas[e]), reward=dx, experience=payload)
    core.shared_updates.pop(e - core.cfg.catch_up_episodes, None)  # a long run keeps a window, not its history


# -- exchanges -----------------------------------------------------------------------------
def _place(core, lattice: Lattice, e: int, step: int, displacement, first_round: int) -> None:
    core.faces = {}
    for p in placements(lattice, e, step, displacement, core.members.live, core.faults.cut(e, step)):
        core.faces[p.module] = p.faces
        core.send(p.module, p)
    core.exchange_round = first_round


def _exchange(core, e: int, first_round: int = 0, clock=None, updated=None) -> Wait:
    """Run the exchange clock (None: the condition's) among the live modules to its end; the rounds it used.

    ``updated`` keeps the UpdateDones that come while it runs (the parameter
    rounds: a module done with its last round learns and says so at once)."""
    clock = core.clock if clock is None else clock
    core.running_clock = clock
    core.exchange_round = first_round
    timeout = core.cfg.reply_timeout
    core.last_heard[list(core.members.live)] = core.now
    core.ticks(clock.start(e, core.members.live, core.now, first_round))
    while not clock.done:
        now = core.now
        if clock.deadline is not None and now >= clock.deadline:
            core.ticks(clock.poll(now))
            continue
        silent = [i for i in clock.live if now - core.last_heard[i] > timeout] if core.idle else []
        for i in silent:
            core.lose(i, "silent", f"nothing for {timeout:g} s in an exchange")
        if silent:
            continue
        quiet = min(core.last_heard[i] for i in clock.live) + timeout
        msg = yield from poll(core, quiet if clock.deadline is None else min(clock.deadline, quiet))
        if msg is None:
            continue
        if isinstance(msg, m.RoundDone) and msg.episode == e:
            core.ticks(clock.handle(msg, core.now))
        elif updated is not None and isinstance(msg, m.UpdateDone) and msg.episode == e and msg.module not in updated:
            updated[msg.module] = msg
        else:
            core.reject("unexpected", f"{msg.kind} during the exchange")
    core.running_clock = None
    core.exchange_round = None
    if clock.timeouts:
        core.tally.round_timeouts[e] = core.tally.round_timeouts.get(e, 0) + clock.timeouts
    return clock.rounds


# -- faults ----------------------------------------------------------------------------------
def _inject(core, e: int, t: int) -> Wait:
    """The faults planned for episode e, step t (t = T: the episode's end)."""
    for k, f in core.faults.due(e, t):
        base = {"event": "injected", "fault": k, "kind": f.kind, "module": f.module, "episode": e, "step": t}
        if f.kind == "partition":
            core.record({**base, "group": list(f.group), "until": f.until})
            continue
        if f.kind == "lie":  # the module lies by itself (module_node.lies); the record says when
            core.record({**base, "what": f.what, "until": f.until})
            continue
        if f.kind == "kill-coordinator":
            core.record(base)  # durable before the kill: a resumed run never repeats it
            yield from ask(core, k, "kill-coordinator", -1)
            raise RunAborted("the launcher did not kill the coordinator as planned")
        if f.module not in core.members.live:
            core.record({**base, "event": "skipped", "why": "the module is already lost"})
            continue
        done_at = yield from ask(core, k, "kill" if f.kind == "kill" else "stop", f.module)
        if done_at is not None:
            core.injected[f.module] = (k, done_at)
            core.record({**base, "at": done_at})


def _undo(core, e: int) -> Wait:
    """Restarts, continues and healed partitions due at the start of episode e."""
    for k, f in core.faults.undone_at(e):
        if f.kind == "partition":
            core.record({"event": "healed", "fault": k, "episode": e})
            continue
        if f.module not in core.members.lost:
            continue  # e.g. it was skipped
        action = "restart" if f.kind == "kill" else "cont"
        done_at = yield from ask(core, k, action, f.module)
        if done_at is not None:
            core.record({"event": "restarted" if action == "restart" else "continued", "fault": k,
                          "module": f.module, "episode": e, "at": done_at})
            yield from _await_hello(core, f.module, f"after {action}")


def _await_hello(core, i: int, why: str) -> Wait:
    deadline = core.now + core.cfg.start_timeout
    while i not in core.members.hellos:
        if core.now >= deadline:
            core.record({"event": "did not rejoin", "module": i, "episode": core.episode, "why": why})
            return False
        msg = yield from poll(core, deadline)
        if msg is not None:
            core.reject("unexpected", f"{msg.kind} between episodes")
    return True


def _readmit(core) -> None:
    """Lost modules that said Hello since take part again, from this episode (central: caught up first)."""
    for i, info, hello in core.members.readmit():
        core.last_heard[i] = core.now
        event = {"event": "rejoined", "module": i, "episode": core.episode, "lost_in_episode": info["episode"]}
        if core.rule.shared:
            event["caught_up_from"] = _catch_up(core, i, hello.episodes_done)
        core.record(event)
        core.log(logging.INFO, f"module {i} rejoins in episode {core.episode}")


def _catch_up(core, i: int, episodes_done: int) -> int | None:
    """Send module i the shared updates it missed, in order; the first one sent, or None if some are not held."""
    missed = range(episodes_done, core.episode)
    if any(e not in core.shared_updates for e in missed):
        return None  # before this coordinator began (a resumed run) or the window: its copy stays behind
    for e in missed:
        core.send(i, core.shared_updates[e])
    core.members.behind.discard(i)
    return episodes_done
