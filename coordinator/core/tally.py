"""What one zenoh run's coordinator counts: per-episode metrics, rejected messages, timing.

Core objects: ``Tally`` (the metrics arrays ``dx`` / ``moves`` / ``rounds``
and, on request, ``actions``; the counters of rejected, late and re-asked
messages; the step and episode durations; ``timing`` for timing.json and
``counters`` / ``restore`` for the coordinator's checkpoint) and
``Durations`` (how many, their sum and a histogram: what the timing's mean
and median need, in memory that does not grow with the run). The core
(``coordinator.core.coordinator_core``) fills it; it does no I/O.
"""

import math
from collections import Counter

import numpy as np

from protocol.constants import LOGGED_REJECTS

BIN_RATIO = 1.001
"""Width of a histogram bin of ``Durations``, as the ratio of its ends: a median is within 0.05 % of the exact one."""
_LOG_RATIO = math.log(BIN_RATIO)
_NOTHING = -(2 ** 63)  # the bin of durations of 0 (virtual time that did not move)


class Durations:
    """Durations in seconds: the count and the sum exact, each one kept only as its bin of a log-spaced histogram.

    A run of 100 000 episodes of 50 steps has 5 million steps; a list of them
    is some 160 MB by the end. The bins a run fills are bounded by the spread
    of its durations (some 4 600 from 1 ms to 100 ms), not by their number."""

    def __init__(self):
        self.count = 0
        self.total = 0.0
        self._bins: Counter[int] = Counter()

    def add(self, seconds: float) -> None:
        self.count += 1
        self.total += seconds
        self._bins[math.floor(math.log(seconds) / _LOG_RATIO) if seconds > 0 else _NOTHING] += 1

    def held(self) -> int:
        """Bins in memory."""
        return len(self._bins)

    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def median(self) -> float | None:
        """The median of the durations, each taken as its bin's middle (None: none)."""
        if not self.count:
            return None
        lo, hi = (self.count - 1) // 2, self.count // 2  # the middle one or two, as numpy's median
        got, seen = {}, 0
        for b in sorted(self._bins):
            seen += self._bins[b]
            for rank in (lo, hi):
                if rank < seen:
                    got.setdefault(rank, 0.0 if b == _NOTHING else math.exp((b + 0.5) * _LOG_RATIO))
            if hi in got:
                break
        return (got[lo] + got[hi]) / 2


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
        self.step_seconds = Durations()
        self.episode_seconds = Durations()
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
        steps, eps = self.step_seconds, self.episode_seconds
        mine = self.rejected + (transport_rejected or Counter())
        rejected = {"coordinator": dict(sorted(mine.items()))}
        for i, n in sorted((notes or {}).items()):
            rejected[f"module-{i}"] = n.get("rejected", {})
        return {
            "modules": self.modules, "steps": self.steps, "episodes": eps.count,
            "schedule": schedule,
            "condition": condition,
            "startup_s": round(self.startup_seconds, 4),
            "step_ms_median": _ms(steps.median()),
            "step_ms_mean": _ms(steps.mean()),
            "episode_ms_median": _ms(eps.median()),
            "episode_ms_mean": _ms(eps.mean()),
            "reasks_per_step": self.reasks / steps.count if steps.count else 0.0,
            "rejected_messages": sum(mine.values()),
            "rejected": rejected,
            "late_round_reports": self.late,
            "resumed_at": resumed_at,
        }


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else seconds * 1e3
