"""Progress for long work: a tqdm bar on a terminal, a periodic line off one.

Core objects: ``Progress`` (what is done of a total, and for learning the
smoothed dx of the latest episodes; a bar on a terminal, a line every
``EVERY`` seconds in a log), ``JournalProgress`` (a zenoh run's progress
read from its journal, so the bar sees the dx of episodes played in other
processes) and ``duration`` (seconds as a person reads them).

A line off a terminal reads, for example::

    locomotion-15 central: 1500/4000 ep (38 %), smoothed dx 2.31, 64.2 ep/s, 23 s elapsed, about 39 s left

Smoothed dx is the mean of the latest ``results.WINDOW`` episodes reported,
whichever runs they came from (runs in parallel interleave). The rate is
counted from the first report, so a start-up before the first episode does
not dilute it (and is unknown until a second report).
"""

import os
import sys
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from coordinator import results
from coordinator.core.journal import JOURNAL_FILE

EVERY = 10.0
"""Seconds between progress lines off a terminal."""
DX = results.METRIC_COLUMNS.index("dx")


def duration(seconds: float) -> str:
    """'42 s', '3 min 05 s', '17 h 40 min'."""
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Counts done of total; shows them as a bar (terminal) or a periodic line (log); close() when done."""

    def __init__(self, total: int, desc: str, unit: str = "ep", every: float | None = None,
                 estimate_after: int | None = None, stream=None):
        self.total, self.desc, self.unit = total, desc, unit
        self.every = EVERY if every is None else every
        self.estimate_after = estimate_after
        self.stream = sys.stderr if stream is None else stream
        self.n = 0
        self.recent: deque[float] = deque(maxlen=results.WINDOW)
        self.start = self.last_line = time.monotonic()
        self.first: tuple[float, int] | None = None  # (time, count) of the first report
        terminal = self.stream.isatty()
        self.bar = tqdm(total=total, unit=unit, desc=desc, file=self.stream, smoothing=0.1) if terminal else None

    @property
    def smoothed_dx(self) -> float | None:
        """Mean dx of the latest episodes reported, None before any."""
        return sum(self.recent) / len(self.recent) if self.recent else None

    def rate(self, now: float) -> float | None:
        """Units per second since the first report; None until a second report says how fast it goes."""
        if self.first is None or now <= self.first[0] or self.n <= self.first[1]:
            return None
        return (self.n - self.first[1]) / (now - self.first[0])

    def update(self, k: int = 1) -> None:
        """k more units done."""
        now = time.monotonic()
        if self.first is None:
            self.first = (now, self.n + k)
        before = self.n
        self.n += k
        if self.bar is not None:
            if self.recent:
                self.bar.set_postfix_str(f"dx {self.smoothed_dx:.2f}", refresh=False)
            self.bar.update(k)
        elif now - self.last_line >= self.every:
            self.last_line = now
            self._say(self.line(now))
        if self.estimate_after is not None and before < self.estimate_after <= self.n:
            self._say(self.estimate(now))

    def episodes(self, dx: Sequence[float]) -> None:
        """Episodes done, with their dx."""
        self.recent.extend(float(v) for v in dx)
        self.update(len(dx))

    def line(self, now: float) -> str:
        rate = self.rate(now)
        speed = "rate not known yet" if rate is None else f"{rate:.1f} {self.unit}/s"
        left = "" if rate is None else f", about {duration((self.total - self.n) / rate)} left"
        dx = "" if self.smoothed_dx is None else f", smoothed dx {self.smoothed_dx:.2f}"
        return (f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * self.n / max(1, self.total):.0f} %){dx}, "
                f"{speed}, {duration(now - self.start)} elapsed{left}")

    def estimate(self, now: float) -> str:
        rate = self.rate(now) or self.n / max(now - self.start, 1e-9)
        return (f"{self.desc}: {self.n} {self.unit} done, {1 / rate:.2f} s each; at that pace the {self.total} take "
                f"about {duration(self.total / rate)} after start-up ({duration((self.total - self.n) / rate)} from "
                f"now; later episodes can be slower, as a learning robot moves more)")

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar, or print the last line (none when nothing was done: an error before any work)."""
        if self.bar is not None:
            self.bar.close()
        elif self.n:
            self._say(self.line(time.monotonic()))


class JournalProgress:
    """launch_run's progress callback: feeds a Progress the dx of the episodes the run's journal gained.

    It reads the journal's new bytes, not the launcher's count, so that dx is known; rows it cannot read whole
    (a torn tail, or a first line cut by a journal a resume rewrote) are left for the next call or skipped, and
    an episode is reported once however often a resume replays it."""

    def __init__(self, run_dir: Path, progress: Progress):
        self.path = Path(run_dir) / JOURNAL_FILE
        self.progress = progress
        self.offset = 0
        self.done = 0  # episodes 0..done-1 reported

    def __call__(self, _episodes_done: int) -> None:
        try:
            with open(self.path, "rb") as f:
                if os.fstat(f.fileno()).st_size < self.offset:
                    self.offset = 0  # rewritten shorter by a resume
                f.seek(self.offset)
                chunk = f.read()
        except OSError:
            return
        complete = chunk[:chunk.rfind(b"\n") + 1]
        self.offset += len(complete)
        dx = []
        for line in complete.decode(errors="replace").splitlines():
            fields = line.split(",")
            if len(fields) != len(results.METRIC_COLUMNS) or not fields[1].isdigit() or int(fields[1]) < self.done:
                continue  # the header, a cut line, or an episode reported already
            try:
                dx.append(float(fields[DX]))
            except ValueError:
                continue
            self.done = int(fields[1]) + 1
        if dx:
            self.progress.episodes(dx)

