"""What a watched run's coordinator gives its watchers: its core's effects and events, gathered into episodes.

Core object: ``Tap`` (``effect(effect)`` and ``event(event)``: the
coordinator's driver hands it what its core gave out and took in; each
episode's ``Row`` closes a ``protocol.telemetry.EpisodeView``). Sans-IO: it
keeps arrays and returns views; the driver publishes them.

It reads the core's ``Frame`` effects (the robot at the start and after
every step), the ``Placement`` of the end-of-episode exchange (its faces),
the ``RoundDone`` reports the core receives (each module's value and
whether it converged, per round), the fault events the core records
(``Record``) and the ``Row``. A module's state at a frame: lost from the
step it was lost in (hung when the fault that took it was a hang) until
the episode it rejoined in, restarted in that episode, else acting.
"""

import numpy as np

from coordinator.core.effects import Frame, Received, Record, Row, Send
from protocol import messages as m
from protocol.telemetry import ACTING, FACES, HUNG, LOST, RESTARTED, EpisodeView


class _Episode:
    """What the tap holds of the running episode."""

    def __init__(self, modules: int, steps: int, held: dict[int, int]):
        self.positions = np.zeros((steps + 1, modules, 2), dtype=np.int32)
        self.at = np.zeros(steps + 1)
        # (frame, module, state) from that frame on: the modules lost before, as they were
        self.changes: list[tuple[int, int, int]] = [(0, i, state) for i, state in held.items()]
        self.faces = np.zeros((0, FACES), dtype=np.int32)
        self.reports: dict[tuple[int, int], tuple[float, bool]] = {}  # (round, module) -> (value, converged)
        self.events: list[dict] = []


class Tap:
    """Episodes of a run of `modules` modules and `steps` steps, from its coordinator's effects and events."""

    def __init__(self, modules: int, steps: int):
        self.modules, self.steps = modules, steps
        self.rounds = 0
        """Exchange rounds of the episodes given out so far."""
        self._held: dict[int, int] = {}  # module -> LOST or HUNG, carried into the next episodes
        self._kinds: dict[int, str] = {}  # fault index -> its kind
        self._episode = _Episode(modules, steps, self._held)

    def event(self, event) -> None:
        """An event the core took in (only RoundDone reports matter here)."""
        if isinstance(event, Received) and isinstance(event.message, m.RoundDone):
            msg = event.message
            self._episode.reports[(msg.round, msg.module)] = (float(msg.value), bool(msg.converged))

    def effect(self, effect) -> EpisodeView | None:
        """An effect the core gave out; the finished episode when it is the episode's Row."""
        ep = self._episode
        if isinstance(effect, Frame):
            ep.positions[effect.step] = effect.positions
            ep.at[effect.step] = effect.at
        elif isinstance(effect, Send) and isinstance(effect.message, m.Placement) \
                and effect.message.step == self.steps:
            if len(ep.faces) == 0:
                ep.faces = np.full((self.modules, FACES), m.NO_FACE, dtype=np.int32)
            ep.faces[effect.message.module] = effect.message.faces
        elif isinstance(effect, Record):
            self._record(effect.event)
        elif isinstance(effect, Row):
            return self._close(effect)
        return None

    def _record(self, ev: dict) -> None:
        ep = self._episode
        ep.events.append(ev)
        kind = ev.get("event")
        if kind == "injected":
            self._kinds[ev["fault"]] = ev["kind"]
        elif kind == "lost":
            state = HUNG if self._kinds.get(ev.get("fault")) == "hang" else LOST
            self._held[ev["module"]] = state
            ep.changes.append((min(ev["step"], self.steps), ev["module"], state))
        elif kind == "rejoined":
            self._held.pop(ev["module"], None)
            ep.changes = [c for c in ep.changes if c[1] != ev["module"]] + [(0, ev["module"], RESTARTED)]

    def _close(self, row: Row) -> EpisodeView:
        ep = self._episode
        states = np.full((self.steps + 1, self.modules), ACTING, dtype=np.uint8)
        for frame, i, state in ep.changes:
            states[frame:, i] = state
        rounds = 1 + max((r for r, _ in ep.reports), default=-1)
        values = np.full((rounds, self.modules), np.nan)
        converged = np.zeros((rounds, self.modules), dtype=bool)
        for (r, i), (value, done) in ep.reports.items():
            values[r, i], converged[r, i] = value, done
        view = EpisodeView(episode=row.episode, alpha=row.alpha, beta=row.beta, dx=row.dx, moves=row.moves,
                           rounds=row.rounds, positions=ep.positions, at=ep.at, states=states, faces=ep.faces,
                           first_round=self.rounds, values=values, converged=converged, events=tuple(ep.events))
        self.rounds += rounds
        self._episode = _Episode(self.modules, self.steps, self._held)
        return view
