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

Each effect is small and says one thing, so that a new publish pattern (say,
one put per sender on a key its neighbours subscribe to) is a change to
``Send``/``Broadcast`` and the driver, not to the core's phases.
"""

from collections.abc import Generator
from dataclasses import dataclass

import numpy as np

from protocol import messages as m


# -- events: what happened -----------------------------------------------------
@dataclass(frozen=True, slots=True)
class Received:
    """A valid message arrived for the coordinator."""

    message: m.Message
    """The decoded message (its transport checked it: protocol.messages.open_message)."""


@dataclass(frozen=True, slots=True)
class ModuleGone:
    """A module's liveliness token went away (its process died or lost its session)."""

    module: int
    """The module's id (0..N-1)."""


@dataclass(frozen=True, slots=True)
class Timer:
    """Nothing arrived before the core's deadline (or the driver is just giving the core the time)."""


@dataclass(frozen=True, slots=True)
class LauncherAnswer:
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
@dataclass(frozen=True, slots=True)
class Send:
    """Send a message to one module."""

    module: int
    """The module's id."""
    message: m.Message
    """The message."""


@dataclass(frozen=True, slots=True)
class Broadcast:
    """Send one message to every module."""

    message: m.Message
    """The message."""


@dataclass(frozen=True, slots=True)
class Say:
    """One line of the coordinator's protocol to its launcher ("ready", "progress K", "lost I HOW")."""

    line: str
    """The line, without its newline."""


@dataclass(frozen=True, slots=True)
class Log:
    """A line for the run's log."""

    level: int
    """A ``logging`` level."""
    text: str
    """The line."""


@dataclass(frozen=True, slots=True)
class Row:
    """A completed episode's metrics row (coordinator.results.METRIC_COLUMNS), to be made durable."""

    episode: int
    alpha: float
    beta: float
    dx: float
    moves: int
    rounds: int


@dataclass(frozen=True, slots=True)
class SaveState:
    """The coordinator's checkpoint (a JSON-able dict), to be written atomically."""

    state: dict
    """What ``CoordinatorCore.resume`` takes back."""


@dataclass(frozen=True, slots=True)
class Record:
    """A fault event (injected, lost, rejoined, ...), to be appended durably to the run's event log."""

    event: dict
    """The event, JSON-able; ``at`` is on the driver's clock."""


@dataclass(frozen=True, slots=True)
class AskLauncher:
    """Ask the launcher to act on a process; the answer comes back as a ``LauncherAnswer``."""

    index: int
    """The fault's index in the plan."""
    action: str
    """One of protocol.constants.FAULT_ACTIONS."""
    module: int
    """The module acted on (-1: the coordinator itself)."""


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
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
