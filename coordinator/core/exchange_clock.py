"""The coordinator's side of an agreement exchange: the round clock, sans-IO.

Core objects: ``ExchangeClock`` (one exchange phase: ``start`` / ``handle``
/ ``poll``, ``deadline``, ``done``, ``rounds``, ``ended_by``),
``ClockTiming`` (its timeouts, seconds) and ``clock_for`` (condition ->
clock, the mode being the condition's ``clock`` in ``scenarios.conditions``). The modules' side is ``module_node.exchange``; docs/explanation/agreement.md
fixes the semantics.

It sends ``RoundTick``s to the live modules and reads their ``RoundDone``s;
it returns an ``Outbox`` (``list[(module id, RoundTick)]``) like the cores.
Modes:

- ``converge`` (agree-end, agree-rc): tick round 0; round r closes when
  every live module reported on it, or at ``round_timeout`` (a missing
  report counts as not converged). A module reports the rounds it
  converged in and only every few others (``module_node.averaging``), so
  a report of round r' also reports the rounds since its previous one as
  not converged. The exchange ends after the first round in which every
  module converged, or after ``max_rounds``: the end tick
  ``RoundTick(episode, END_ROUND)``. Otherwise round r + 1 is ticked to
  the modules that did not open it by themselves (the rounds are paced by
  the shares: a module that did not converge in round r opens r + 1 at
  once, so only the ones that converged, or did not report, need the
  tick). Reports of rounds after the open one are kept for their round.
- ``fixed`` (agree-step, one call per time step): rounds first_round ..
  first_round + max_rounds - 1, closing as in ``converge``, then done, with
  no end tick (the next step, or the episode's end, follows). The first
  round is ticked; a module opens the later ones by itself, so only one that
  did not report gets the next tick.
- ``flood`` (flood-id): round r lasts ``flood_period`` (Flood messages
  carry no round); at tick r + 1 every module reports ``RoundDone(r,
  converged = it saw no new id)``. Round r is judged when every report is in
  (or at the next tick; a missing report counts as quiet, so a silent module
  cannot hold the flood open). The exchange ends after ``flood_timeout``
  quiet rounds in a row, or after ``max_rounds``.
- ``gossip``: no rounds; each module reports once, after its last
  activation. ``gossip_settle`` after the last report (pushes still in
  flight land), or at ``gossip_limit`` from the start, the end tick.

``rounds`` is the number of rounds the exchange used (gossip: activations per
module); ``ended_by`` says why it ended; ``timeouts`` counts the rounds of
the exchange closed by ``round_timeout`` with a report missing. ``lose(i)``
takes a module that was found dead or hung out of the running exchange: its
report is no longer waited for (docs/explanation/faults.md).
"""

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

from module_node.exchange import END_ROUND, Outbox
from protocol import messages as m
from protocol.constants import FLOOD_PERIOD, GOSSIP_LIMIT, GOSSIP_SETTLE, ROUND_TIMEOUT
from protocol.errors import MisuseError
from scenarios.conditions import CLOCKS, CONDITIONS
from scenarios.loader import Agreement

MODES = tuple(mode for mode in CLOCKS if mode != "none")


@dataclass(frozen=True, slots=True)
class ClockTiming:
    """How long the clock waits, in seconds of the driver's clock."""

    round_timeout: float = ROUND_TIMEOUT
    """converge/fixed: a round closes after this long even if some RoundDone is missing."""
    flood_period: float = FLOOD_PERIOD
    """flood: the length of one flooding round."""
    gossip_settle: float = GOSSIP_SETTLE
    """gossip: wait after the last module's report, for pushes in flight."""
    gossip_limit: float = GOSSIP_LIMIT
    """gossip: the exchange ends this long after its start at the latest."""


class ExchangeClock:
    """One exchange phase of one episode at a time, driven by RoundDone and time."""

    def __init__(self, mode: str, *, max_rounds: int, flood_timeout: int = 1, timing: ClockTiming = ClockTiming()):
        if mode not in MODES:
            raise MisuseError(f"clock mode {mode!r} is not one of {', '.join(MODES)}")
        if max_rounds < 0 or (mode != "fixed" and max_rounds < 1) or flood_timeout < 1:
            raise MisuseError(f"max_rounds {max_rounds} / flood_timeout {flood_timeout} out of range")
        self.mode = mode
        self.max_rounds = max_rounds
        self.flood_timeout = flood_timeout
        self.timing = timing
        self.episode = -1
        self.live: tuple[int, ...] = ()
        self.done = True
        self.rounds = 0
        """Rounds used so far in this exchange (gossip: the most activations reported)."""
        self.ended_by = ""
        """Why the exchange ended: 'converged', 'quiet', 'reported', 'max_rounds', 'timeout', 'rounds' or 'no live module'."""
        self.rejected: Counter[str] = Counter()
        self.timeouts = 0
        """Rounds of this exchange closed by round_timeout with a report missing."""
        self._deadline: float | None = None
        self._round = 0
        self._reports: dict[int, bool] = {}
        self._ahead: dict[int, dict[int, bool]] = {}  # converge/fixed: reports of rounds after the open one

    @property
    def open_round(self) -> int:
        """The round ticked last (the one in progress while the exchange runs)."""
        return self._round

    @property
    def deadline(self) -> float | None:
        """When ``poll`` has something to do (None: it waits for messages only, or is done)."""
        return None if self.done else self._deadline

    def start(self, episode: int, live: Iterable[int], now: float, first_round: int = 0) -> Outbox:
        """Begin the exchange of ``episode`` among the ``live`` module ids."""
        if not self.done:
            raise MisuseError(f"exchange of episode {self.episode} is still running")
        self.episode = episode
        self.live = tuple(sorted(set(live)))
        self.done = False
        self.rounds = 0
        self.timeouts = 0
        self.ended_by = ""
        self._round = first_round
        self._last = first_round + self.max_rounds - 1
        self._reports = {}
        self._ahead = {}
        if self.mode == "gossip":
            self._deadline = now + self.timing.gossip_limit
            return [] if self.live else self._end("reported")
        if self.mode == "fixed" and self.max_rounds == 0:
            self._finish("rounds")
            return []
        if self.mode == "flood":
            self._quiet = 0
            self._judged = first_round - 1
        return self._tick(now)

    def handle(self, msg: m.Message, now: float) -> Outbox:
        """A module's ``RoundDone``."""
        if not isinstance(msg, m.RoundDone):
            return self._reject(f"unexpected {getattr(msg, 'kind', type(msg).__name__)}")
        if self.done or msg.episode != self.episode:
            return self._reject("not the running exchange")
        if msg.module not in self.live:
            return self._reject("not a live module")
        if self.mode == "gossip":
            if msg.module in self._reports:
                return self._reject("duplicate")
            self._reports[msg.module] = True
            self.rounds = max(self.rounds, msg.round)
            if len(self._reports) == len(self.live):
                self._deadline = now + self.timing.gossip_settle
            return []
        if self.mode == "converge" and self._round <= msg.round <= self._last:
            return self._report(msg, now)
        if self.mode == "fixed" and self._round < msg.round <= self._last:
            ahead = self._ahead.setdefault(msg.round, {})
            if msg.module in ahead:
                return self._reject("duplicate")
            ahead[msg.module] = msg.converged
            return []
        wanted = self._round - 1 if self.mode == "flood" else self._round
        if msg.round != wanted or (self.mode == "flood" and wanted <= self._judged):
            return self._reject("not the open round")
        if msg.module in self._reports:
            return self._reject("duplicate")
        self._reports[msg.module] = msg.converged
        if len(self._reports) < len(self.live):
            return []
        if self.mode == "flood":
            return self._judge_flood()
        return self._close_round(now)

    def _report(self, msg: m.RoundDone, now: float) -> Outbox:
        """converge: a report of the open round or a later one; it also says the module did not converge
        in the rounds since its previous report (a module reports only some of those, module_node.averaging)."""
        i, r = msg.module, msg.round
        if i in (self._reports if r == self._round else self._ahead.get(r, ())):
            return self._reject("duplicate")
        self._reports.setdefault(i, False)
        for k in range(self._round + 1, r):
            self._ahead.setdefault(k, {}).setdefault(i, False)
        (self._reports if r == self._round else self._ahead.setdefault(r, {}))[i] = msg.converged
        if len(self._reports) < len(self.live):
            return []
        return self._close_round(now)

    def lose(self, module: int, now: float) -> Outbox:
        """Module ``module`` is gone: stop waiting for it (close the round if it was the last missing)."""
        if self.done or module not in self.live:
            return []
        self.live = tuple(i for i in self.live if i != module)
        self._reports.pop(module, None)
        for ahead in self._ahead.values():
            ahead.pop(module, None)
        if not self.live:
            self._finish("no live module")
            return []
        if len(self._reports) < len(self.live):
            return []
        if self.mode == "gossip":
            self._deadline = now + self.timing.gossip_settle
            return []
        if self.mode == "flood":
            return self._judge_flood() if self._judged < self._round - 1 else []
        return self._close_round(now, everyone=True)

    def poll(self, now: float) -> Outbox:
        """Act on the deadline if it has passed."""
        if self.done or self._deadline is None or now < self._deadline:
            return []
        if self.mode == "gossip":
            return self._end("reported" if len(self._reports) == len(self.live) else "timeout")
        if self.mode == "flood":
            out = self._judge_flood() if self._judged < self._round - 1 else []
            if self.done:
                return out
            if self._round >= self._last:
                self.rounds = self.max_rounds
                return out + self._end("max_rounds")
            self._round += 1
            return out + self._tick(now)
        if len(self._reports) < len(self.live):
            self.timeouts += 1
        return self._close_round(now, everyone=True)

    # -- internals -------------------------------------------------------------
    def _tick(self, now: float, opened: frozenset[int] = frozenset()) -> Outbox:
        """Tick the open round to the live modules that have not opened it (``opened``: by themselves)."""
        if self.mode != "flood":
            self._reports = self._ahead.pop(self._round, {})
        self._deadline = now + (self.timing.flood_period if self.mode == "flood" else self.timing.round_timeout)
        tick = m.RoundTick(episode=self.episode, round=self._round)
        return [(i, tick) for i in self.live if i not in opened]

    def _close_round(self, now: float, everyone: bool = False) -> Outbox:
        """Close the open round (and those its kept reports complete); ``everyone``: tick the next to every module."""
        out: Outbox = []
        while True:
            self.rounds += 1
            reports = self._reports
            converged = len(reports) == len(self.live) and all(reports.values())
            if self.mode == "converge" and converged:
                return out + self._end("converged")
            if self._round >= self._last:
                if self.mode == "fixed":
                    self._finish("rounds")
                    return out
                return out + self._end("max_rounds")
            # Who opened the next round by itself: converge, a module that did not converge; fixed, every reporter.
            opened = frozenset() if everyone else frozenset(
                i for i, c in reports.items() if self.mode == "fixed" or not c)
            everyone = False
            self._round += 1
            out += self._tick(now, opened)
            if len(self._reports) < len(self.live):  # reports kept from ahead may close it at once
                return out

    def _judge_flood(self) -> Outbox:
        """Judge round _round - 1 from its reports (missing ones count as quiet)."""
        self._judged = self._round - 1
        quiet = all(self._reports.values())
        self._reports = {}
        self._quiet = self._quiet + 1 if quiet else 0
        self.rounds = self._judged + 1
        if self._quiet >= self.flood_timeout:
            return self._end("quiet")
        return []

    def _end(self, why: str) -> Outbox:
        self._finish(why)
        tick = m.RoundTick(episode=self.episode, round=END_ROUND)
        return [(i, tick) for i in self.live]

    def _finish(self, why: str) -> None:
        self.done = True
        self.ended_by = why
        self._deadline = None

    def _reject(self, reason: str) -> Outbox:
        self.rejected[reason] += 1
        return []


def parameter_clock_for(condition: str, agreement: Agreement, timing: ClockTiming = ClockTiming()) -> ExchangeClock | None:
    """The clock of ``condition``'s parameter rounds (None: it keeps its theta, or k = 0): fixed, k rounds,
    numbered from ``PARAMETER_ROUND``."""
    if not CONDITIONS[condition].averages_parameters or agreement.parameter_rounds == 0:
        return None
    return ExchangeClock("fixed", max_rounds=agreement.parameter_rounds, timing=timing)


def clock_for(condition: str, agreement: Agreement, timing: ClockTiming = ClockTiming()) -> ExchangeClock | None:
    """The clock of ``condition``'s exchanges (None: it has none). agree-step's runs k rounds per start;
    averaging's runs to the round limit (a budget, when there is one)."""
    mode = CONDITIONS[condition].clock
    if mode == "none":
        return None
    max_rounds = {"fixed": agreement.step_exchanges, "converge": agreement.round_limit}.get(mode, agreement.max_rounds)
    return ExchangeClock(mode, max_rounds=max_rounds, flood_timeout=agreement.flood_timeout, timing=timing)
