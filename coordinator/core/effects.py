"""What goes into the coordinator's core and what comes out: events and effects, as values.

Core objects: the events (``Received``, ``ModuleGone``,
``Timer``, ``LauncherAnswer``) that a driver hands to
``coordinator.core.coordinator_core.CoordinatorCore.handle(event, now)``,
and the effects it returns (``Send``, ``Broadcast``, ``Say``, ``Log``,
``Row``, ``SaveState``, ``Record``, ``AskLauncher``, and ``Frame`` for a
run that is watched), and ``RunAborted``,
what the core raises when the run cannot go on. A driver (the zenoh
adapter ``coordinator.core.zenoh_coordinator``, the in-memory stack
``coordinator.simulation.memory_stack``) turns transport deliveries into events
and carries out the effects in order: sending, printing, logging and writing
are the driver's; deciding is the core's.

Events and effects are frozen msgspec Structs, not dataclasses: a few are
made for every message, and a Struct is made in a sixth of the time
(about 70 ns against 470). Each effect is small and says one thing, so that a new publish pattern (say,
one put per sender on a key its neighbours subscribe to) is a change to
``Send``/``Broadcast`` and the driver, not to the core's phases.
"""

from collections.abc import Generator

import msgspec
import numpy as np

from protocol import messages as m


# -- events: what happened -----------------------------------------------------
class Received(msgspec.Struct, frozen=True, gc=False):
    """A valid message arrived for the coordinator."""

    message: m.Message
    """The decoded message (its transport checked it: protocol.messages.open_message)."""


class ModuleGone(msgspec.Struct, frozen=True, gc=False):
    """A module's liveliness token went away (its process died or lost its session)."""

    module: int
    """The module's id (0..N-1)."""


class Timer(msgspec.Struct, frozen=True, gc=False):
    """Nothing arrived before the core's deadline (or the driver is just giving the core the time)."""


class LauncherAnswer(msgspec.Struct, frozen=True, gc=False):
    """The launcher's answer to an ``AskLauncher``."""

    index: int
    """The fault's index in the plan."""
    done_at: float | None
    """When it was done, on the wall clock as ``CoordinatorCore.stamp`` (None: not done)."""
    why: str = ""
    """Why not, when not done."""


Event = Received | ModuleGone | Timer | LauncherAnswer
Wait = Generator[float | None, Event, object]
"""A phase of the core: yields the deadline it waits for (None: only for an event), receives the event."""


# -- effects: what to do ----------------------------------------------------------
class Send(msgspec.Struct, frozen=True, gc=False):
    """Send a message to one module."""

    module: int
    """The module's id."""
    message: m.Message
    """The message."""


class Broadcast(msgspec.Struct, frozen=True, gc=False):
    """Send one message to every module."""

    message: m.Message
    """The message."""


class Say(msgspec.Struct, frozen=True, gc=False):
    """One line of the coordinator's protocol to its launcher ("ready", "progress K", "lost I HOW")."""

    line: str
    """The line, without its newline."""


class Log(msgspec.Struct, frozen=True, gc=False):
    """A line for the run's log."""

    level: int
    """A ``logging`` level."""
    text: str
    """The line."""


class Row(msgspec.Struct, frozen=True, gc=False):
    """A completed episode's metrics row (coordinator.results.METRIC_COLUMNS), to be made durable."""

    episode: int
    alpha: float
    beta: float
    dx: float
    moves: int
    rounds: int


class SaveState(msgspec.Struct, frozen=True):
    """The coordinator's checkpoint (a JSON-able dict), to be written atomically."""

    state: dict
    """What ``CoordinatorCore.resume`` takes back."""


class Record(msgspec.Struct, frozen=True):
    """A fault event (injected, lost, rejoined, ...), to be appended durably to the run's event log."""

    event: dict
    """The event, JSON-able; ``at`` is on the driver's clock."""


class AskLauncher(msgspec.Struct, frozen=True, gc=False):
    """Ask the launcher to act on a process; the answer comes back as a ``LauncherAnswer``."""

    index: int
    """The fault's index in the plan."""
    action: str
    """One of protocol.constants.FAULT_ACTIONS."""
    module: int
    """The module acted on (-1: the coordinator itself)."""


class Frame(msgspec.Struct, frozen=True, eq=False):
    """The robot at an episode's start (step 0) or after step t - 1 (step t), for a watcher to show."""

    episode: int
    step: int
    positions: np.ndarray
    """N x 2 int: every module's cell (the lattice's copy)."""
    at: float
    """When, on the wall clock (``CoordinatorCore.stamp``)."""


Effect = Send | Broadcast | Say | Log | Row | SaveState | Record | AskLauncher | Frame


class RunAborted(Exception):
    """The run cannot go on: every module is lost, the start failed, or the launcher went away."""
