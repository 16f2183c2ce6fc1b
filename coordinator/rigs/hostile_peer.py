"""A hostile zenoh peer beside a live run: it listens, captures genuine envelopes, and attacks the run's keys.

Core objects: ``HostilePeer`` (listen on an endpoint the run's processes
connect to; learn the run id from the first key heard; capture a first
batch of genuine envelopes (``FIRST_CAPTURE``); publish ``count`` messages,
at most ``rate`` a second, cycling through ``LIVE_KINDS``, capturing on),
``LIVE_KINDS`` and ``CAPTURED``. Used by ``dgaps fuzz``
(``coordinator.analysis.fuzzing.fuzz_live``).

What it publishes, in turn: an input of ``coordinator.analysis.fuzzing``'s
stream (random or mutated bytes, sealed with a key that is not the run's),
a captured genuine envelope with a few bytes changed, a valid message sealed
with the right run id but a stranger's key, one sealed for another run, and
a captured genuine envelope verbatim (a replay). Its own puts come back to
its subscription; it does not capture those. It holds no run key, as an
attacker on the network would not.
"""

import secrets
import threading
import time
from collections import Counter

import numpy as np

from coordinator.analysis.fuzzing import HostileInputs
from protocol.envelope import Seal
from protocol.mutation import mutate, random_edits
from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport

CAPTURED = 2000
"""Genuine envelopes the peer keeps to mutate and replay."""
FIRST_CAPTURE = (200, 5.0)
"""Before it publishes anything: this many envelopes captured, or this many seconds after hearing the run."""
LIVE_KINDS = ("hostile input", "mutated capture", "stranger's key", "another run", "replay")
"""What the peer publishes, in turn."""


class HostilePeer:
    """A peer listening on endpoint that attacks the first run it hears (of `modules` modules).

    It publishes count messages, at most rate a second, from its own thread; close() stops it."""

    def __init__(self, endpoint: str, modules: int, count: int, rate: float, seed: int):
        self.endpoint, self.modules, self.count, self.rate = endpoint, modules, count, rate
        self.rng = np.random.default_rng([seed, 1])
        self.stop = threading.Event()
        self.run_id: str | None = None
        self.sent: Counter[str] = Counter()
        """Messages published, by kind (LIVE_KINDS)."""
        self.captured: list[tuple[str, bytes]] = []
        self.error: str | None = None
        """What ended the attack early, if anything did."""
        self._own: set[int] = set()  # hashes of what it published: its own puts come back to it
        self._me = ZenohTransport(ZenohOptions(listen=(endpoint,)), "dgaps/**")
        self._thread = threading.Thread(target=self._attack, name="hostile-peer", daemon=True)
        self._thread.start()

    def _hear(self, timeout: float) -> bool:
        """Take one delivery (learn the run id, capture the envelope); False if none came."""
        event = self._me.recv(timeout)
        if isinstance(event, Delivery) and event.key.startswith("dgaps/"):
            self.run_id = self.run_id or event.key.split("/")[1]
            if len(self.captured) < CAPTURED and hash(event.payload) not in self._own:
                self.captured.append((event.key, event.payload))
        return event is not None

    def _attack(self) -> None:
        try:
            while self.run_id is None and not self.stop.is_set():
                self._hear(0.1)
            if self.run_id is None:
                return
            until = time.monotonic() + FIRST_CAPTURE[1]
            while len(self.captured) < FIRST_CAPTURE[0] and time.monotonic() < until and not self.stop.is_set():
                self._hear(0.05)
            prefix = f"dgaps/{self.run_id}"
            keys = [f"{prefix}/coord/in", f"{prefix}/mod/*/all"] + [
                f"{prefix}/mod/{j}/{kind}" for j in range(self.modules) for kind in ("x", "ctl", "place")]
            stranger = Seal(self.run_id, secrets.token_bytes(32), sender=0)  # the right run id, not the run's key
            inputs = HostileInputs(self.rng, stranger)
            other = Seal("0123456789abcdef", secrets.token_bytes(32), sender=0)
            t0 = time.monotonic()
            k = 0
            while k < self.count and not self.stop.is_set():
                while len(self.captured) < CAPTURED and self._hear(0):
                    pass
                what = LIVE_KINDS[k % len(LIVE_KINDS)]
                key, data = self._one(what, keys, inputs, stranger, other)
                self._own.add(hash(data))
                self._me.send(key, data)
                self.sent[what] += 1
                k += 1
                ahead = k / self.rate - (time.monotonic() - t0)
                if ahead > 0:
                    self.stop.wait(ahead)
            while not self.stop.is_set():  # done: go on capturing (and draining its queue) until closed
                self._hear(0.1)
        except Exception as exc:  # reported, not raised: the run must still be stopped and checked
            self.error = f"{type(exc).__name__}: {exc}"

    def _pick(self, items):
        return items[int(self.rng.integers(len(items)))]

    def _one(self, what: str, keys: list[str], inputs: HostileInputs, stranger: Seal, other: Seal):
        if what == "replay" and self.captured:
            return self._pick(self.captured)
        if what == "mutated capture" and self.captured:
            key, data = self._pick(self.captured)
            return key, mutate(data, random_edits(self.rng))
        key, body = self._pick(keys), self._pick(inputs.valid["message"])
        if what == "stranger's key":
            return key, stranger.seal(body, key)
        if what == "another run":
            return key, other.seal(body, key)
        return key, inputs.draw()[1]

    def close(self) -> None:
        self.stop.set()
        self._thread.join(30)
        self._me.close()
