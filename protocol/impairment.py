"""Injected message impairment for one sender: loss, duplication, delay, reordering.

Core object: ``Impairment``, a sans-IO queue between a sender and its
transport. ``send(payload, now)`` takes a message (any object: the zenoh
transport passes (key, bytes)); ``due(now)`` returns the payloads to put on
the wire now, in order; ``next_due()`` says when to ask again. Draws come
from the generator passed in (a seeded stream), so an impaired run is
reproducible in what it drops and duplicates. ``latency_ms`` is a fixed
delay every message gets on top, in order: a link's latency, which is what
``coordinator.rigs.delay_line`` applies to a byte stream between hosts.
"""

import heapq
import itertools

import numpy as np

REORDER_HOLD_S = 0.005
"""A message held back for reordering goes out after the next one, or after this long."""


class Impairment:
    def __init__(self, rng: np.random.Generator, loss: float = 0.0, duplicate: float = 0.0,
                 delay_ms: float = 0.0, reorder: float = 0.0, latency_ms: float = 0.0):
        for name, p in (("loss", loss), ("duplicate", duplicate), ("reorder", reorder)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} probability {p} outside 0..1")
        for name, ms in (("delay_ms", delay_ms), ("latency_ms", latency_ms)):
            if ms < 0:
                raise ValueError(f"{name} {ms} is negative")
        self._rng = rng
        self.loss, self.duplicate, self.delay_s, self.reorder = loss, duplicate, delay_ms / 1000.0, reorder
        self.latency_s = latency_ms / 1000.0
        self._queue: list[tuple[float, int, bytes]] = []
        self._held: tuple[float, bytes] | None = None
        self._seq = itertools.count()
        self.dropped = self.duplicated = self.reordered = 0

    @property
    def active(self) -> bool:
        return bool(self.loss or self.duplicate or self.delay_s or self.reorder or self.latency_s)

    def _push(self, at: float, payload: bytes) -> None:
        heapq.heappush(self._queue, (at, next(self._seq), payload))

    def send(self, payload: bytes, now: float) -> None:
        # One draw of each kind per message, in a fixed order, so the stream
        # position depends only on how many messages were sent.
        lose, dup, hold, lag = self._rng.random(4)
        if lose < self.loss:
            self.dropped += 1
            return
        at = now + self.latency_s + lag * self.delay_s
        if hold < self.reorder and self._held is None:
            self.reordered += 1
            self._held = (now + REORDER_HOLD_S, payload)
        else:
            self._push(at, payload)
            if self._held is not None:
                # The held message goes out right behind this one.
                self._push(at, self._held[1])
                self._held = None
        if dup < self.duplicate:
            self.duplicated += 1
            self._push(at, payload)

    def due(self, now: float) -> list[bytes]:
        if self._held is not None and self._held[0] <= now:
            self._push(self._held[0], self._held[1])
            self._held = None
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def next_due(self) -> float | None:
        times = [t for t, _, _ in self._queue[:1]] + ([self._held[0]] if self._held else [])
        return min(times) if times else None
