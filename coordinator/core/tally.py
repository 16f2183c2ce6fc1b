"""What one zenoh run's coordinator counts: per-episode metrics, rejected messages, timing.

Core object: ``Tally`` (the metrics arrays ``dx`` / ``moves`` / ``rounds``
and, on request, ``actions``; the counters of rejected, late and re-asked
messages; the step and episode durations; ``timing`` for timing.json and
``counters`` / ``restore`` for the coordinator's checkpoint). The core
(``coordinator.core.coordinator_core``) fills it; it does no I/O.
"""

from collections import Counter

import numpy as np

from protocol.constants import LOGGED_REJECTS


class Tally:
    """The counts of one run of `episodes` episodes of `steps` steps with `modules` modules."""

    def __init__(self, episodes: int, steps: int, modules: int, record_actions: bool):
        self.modules = modules
        self.steps = steps
        self.dx = np.zeros(episodes)
        self.moves = np.zeros(episodes, dtype=np.int64)
        self.rounds = np.zeros(episodes, dtype=np.int64)
        self.actions = (np.full((episodes, steps, modules), -1, dtype=np.int8) if record_actions else None)
        """episodes x T x N chosen actions (-1: no decision), when recorded."""
        self.rejected: Counter[str] = Counter()
        self.late = 0
        """RoundDone reports for a round the clock had already closed."""
        self.reasks = 0
        """Observe messages sent again because an earlier move changed the observation."""
        self.step_seconds: list[float] = []
        self.episode_seconds: list[float] = []
        self.round_timeouts: dict[int, int] = {}
        """Episode -> rounds of its exchanges closed by the round timeout."""
        self.startup_seconds = 0.0

    def reject(self, reason: str) -> bool:
        """Count one rejected message; whether it is still one to log."""
        self.rejected[reason] += 1
        return sum(self.rejected.values()) <= LOGGED_REJECTS

    def counters(self) -> dict:
        """The counters a checkpoint keeps."""
        return {"rejected": dict(self.rejected), "late": self.late, "reasks": self.reasks}

    def restore(self, state: dict, rows: list[list[str]]) -> None:
        """The counters of a checkpoint and the metrics of the journal's rows (episodes 0 .. len(rows) - 1)."""
        for e, row in enumerate(rows):
            self.dx[e], self.moves[e], self.rounds[e] = float(row[4]), int(row[5]), int(row[6])
        self.rejected = Counter(state["rejected"])
        self.late, self.reasks = state["late"], state["reasks"]

    def timing(self, *, schedule: str, condition: str, resumed_at: int | None,
               transport_rejected: Counter | None = None, notes: dict | None = None) -> dict:
        """What the run's clock measured (timing.json); the transport's rejects and the modules' notes added."""
        steps = np.asarray(self.step_seconds) * 1e3
        eps = np.asarray(self.episode_seconds) * 1e3
        mine = self.rejected + (transport_rejected or Counter())
        rejected = {"coordinator": dict(sorted(mine.items()))}
        for i, n in sorted((notes or {}).items()):
            rejected[f"module-{i}"] = n.get("rejected", {})
        return {
            "modules": self.modules, "steps": self.steps, "episodes": len(eps),
            "schedule": schedule,
            "condition": condition,
            "startup_s": round(self.startup_seconds, 4),
            "step_ms_median": float(np.median(steps)) if len(steps) else None,
            "step_ms_mean": float(steps.mean()) if len(steps) else None,
            "episode_ms_median": float(np.median(eps)) if len(eps) else None,
            "episode_ms_mean": float(eps.mean()) if len(eps) else None,
            "reasks_per_step": self.reasks / len(steps) if len(steps) else 0.0,
            "rejected_messages": sum(mine.values()),
            "rejected": rejected,
            "late_round_reports": self.late,
            "resumed_at": resumed_at,
        }
