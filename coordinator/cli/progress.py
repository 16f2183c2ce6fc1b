"""Progress for long work: a tqdm bar on a terminal, a periodic line in a log.

Core object: ``progress_bar``. Off a terminal, ``every`` seconds between
lines, or silence when it is None (``dgaps run`` is quiet when piped).
"""

import sys
import time

from tqdm import tqdm


class _PeriodicLine:
    """The part of tqdm's interface we use, printing one line every `every` seconds."""

    def __init__(self, total: int, desc: str, unit: str, every: float):
        self.total, self.desc, self.unit, self.every = total, desc, unit, every
        self.n = 0
        self.start = self.last = time.monotonic()

    def update(self, k: int = 1) -> None:
        self.n += k
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self.start
        rate = self.n / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        print(f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * self.n / max(1, self.total):.0f} %), "
              f"{elapsed:.0f} s elapsed, about {eta:.0f} s to go", file=sys.stderr, flush=True)

    def close(self) -> None:
        self._line(time.monotonic())


def progress_bar(total: int, desc: str, unit: str = "ep", every: float | None = None):
    if sys.stderr.isatty() or every is None:
        return tqdm(total=total, unit=unit, desc=desc, disable=None, smoothing=0.1)
    return _PeriodicLine(total, desc, unit, every)
