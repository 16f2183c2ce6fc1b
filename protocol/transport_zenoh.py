"""The zenoh adapter: the runtime's one way onto zenoh.

Besides it only ``protocol.router`` (a router-mode session) and
``coordinator.rigs.zenoh_floor`` (the benchmark's plain zenoh-python floor) import
zenoh.

Core objects: ``ZenohOptions`` (how a process joins the zenoh network),
``zenoh_config`` (options -> ``zenoh.Config``), ``Delivery`` / ``Inbound``
/ ``Presence`` (what ``recv`` returns), ``Wakeup`` (an event a process
posts to itself), ``ZenohTransport`` (one session carrying bytes: one
subscription, an optional liveliness watch and token, express publishers,
an optional ``protocol.impairment.Impairment`` on chosen sends) and
``MessageTransport`` (the same session carrying the run's messages, sealed
by a ``protocol.envelope.Seal``, with a ``protocol.wire_count.WireCount``
of every put and delivery, ``wire``: what every process of a run uses).

Receiving: the subscription uses a zenoh channel handler (FIFO) that the
process's main thread pulls itself (``recv``), as the plain zenoh floor
does: no thread between zenoh's receive thread and the caller, so a message
costs one thread hand-off, and no second Python thread competes for the
GIL. zenoh's blocking ``recv`` has no timeout, so an alarm thread
(``_Alarm``) wakes the main thread when its deadline passes, with an empty
put on a key of its own subscription (``wake_key``) that never leaves the
session. The liveliness watch's rare events, and ``post`` (from a signal
handler), go on a side queue and wake it the same way. So the main loop
waits with a timeout and never runs inside a zenoh callback. ``close``
closes the session, which closes the channel. A ``MessageTransport``'s
``recv`` opens every envelope, decodes its message and checks it against
the envelope's sender (``protocol.messages.open_message``: the one check a message
gets) and drops what does not pass (counted in ``rejected`` by reason, the
first ``LOGGED_REJECTS`` logged), so it returns only this run's valid
messages, each counted by its kind as it comes.

Sending: one express publisher per destination key (no batching: every
message here is small and on a latency path), reliable, with congestion
control BLOCK, because a dropped message would change the learning run.
The first ``MAX_PUBLISHERS`` keys get a declared publisher; a put on any
later key goes through the session (the same express, reliable put): a
module's exchange key names its neighbours of the moment, so a long run
meets ever more of them, and each declared publisher kept holds some 4 KB
of zenoh's memory.
``send(key, ..., impaired=True)`` goes through the impairment instead
(injected loss, duplication, delay, reordering; docs/explanation/faults.md): a sender
thread puts each message on the wire when the impairment says it is due.

Embedded default (no config file): peer mode, multicast scouting off, listen
and connect exactly on the endpoints given, large TCP receive buffers
(``RECEIVE_BUFFER``), no shared memory (zenoh's default sends every put of
3 KB or more through a 16 MB shared-memory pool per process, which every
peer on the host maps, with two watchdog threads: measured here, an
agree-rc module held 226 MB resident, 57 MB PSS and 9 threads with it, 104
MB, 21 MB and 7 without, at the same CPU per episode). With a config file, the file is
the base and the endpoints given here replace its listen / connect lists.
"""

import collections
import logging
import math
import re
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from protocol.constants import LOGGED_REJECTS
from protocol.envelope import Seal
from protocol.errors import ProtocolError
from protocol.impairment import Impairment
from protocol.messages import Message, open_message, seal_message
from protocol.wire_count import NO_EPISODE, WireCount

log = logging.getLogger("dgaps.transport")

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
SMALL_RUNTIME = {
    "ZENOH_RUNTIME": "(app: (worker_threads: 1, max_blocking_threads: 1), acc: (handover: app), "
                     "tx: (worker_threads: 1, max_blocking_threads: 1), rx: (worker_threads: 2, max_blocking_threads: 1), "
                     "net: (handover: app))",
}
"""Environment for a child process: four zenoh threads (app, tx, two rx), at most one blocking thread each.

With N + 1 processes on a few cores, zenoh's default pools (sized by the
core count, up to 50 blocking threads each) only add thread hand-offs and
memory; the accept and network pools are idle after start-up, so they run
on the app pool. Measured here (15 modules, interleaved runs): a step
about 25 % shorter than one worker per pool (which had 12-25 threads per
module), and shorter than everything on one thread. Read by zenoh when
the first session opens, so it must be in the environment the process
starts with.

The receive pool keeps zenoh's own default of two workers: closing a link
can hold its worker for up to 10 s in close(2) (zenoh sets SO_LINGER 10 s
on every TCP link, and a peer stopped past the lease leaves unsent bytes in
the socket), and with one worker nothing else is received meanwhile: every
module looks silent and is lost (docs/explanation/faults.md, "A hang longer than the
lease")."""


QUEUE_SIZE = 1 << 16
"""Messages the subscription's FIFO holds before zenoh's receive thread waits for the main thread.

A waiting receive thread reads nothing else, liveliness and the lease's
keep-alives included, so the FIFO is sized for bursts (central's
broadcasts, the catch-up after a long stop) that a main thread busy for a
second (a checkpoint, an evaluation) has not yet taken; it takes memory
only as it fills."""


MAX_PUBLISHERS = 64
"""Declared publishers a transport keeps (see Sending above; the keys a process needs to match come first)."""


RECEIVE_BUFFER = 4 * 1024 * 1024
"""Bytes of a TCP link's receive buffer in the embedded default (the kernel caps it at net.core.rmem_max).

A stopped process's kernel still takes in what fits in its buffer, so what
its peers send it within the lease is not left unsent in their sockets; a
link closed with unsent bytes blocks a zenoh thread in close(2) for up to
10 s (zenoh's SO_LINGER; docs/explanation/faults.md, "A hang longer than the lease").
The default buffer (128 KB, grown only as the process reads) filled within
a few seconds of central's broadcasts; memory is taken only as it fills."""


def free_loopback_endpoint() -> str:
    """A tcp endpoint on 127.0.0.1 with a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@dataclass(frozen=True, slots=True)
class ZenohOptions:
    """How a process joins the zenoh network."""

    config_file: str | None = None
    """A zenoh JSON5 config file to start from (mode, endpoints, ...); None: the embedded default."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, e.g. tcp/127.0.0.1:7447; replace the file's connect list when given."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on; replace the file's listen list when given."""


def _json_list(items) -> str:
    return "[" + ", ".join(f'"{e}"' for e in items) + "]"


def zenoh_config(options: ZenohOptions) -> zenoh.Config:
    """The zenoh.Config for options (see the module docstring for the rules)."""
    for e in (*options.connect, *options.listen):
        if not isinstance(e, str) or "/" not in e or '"' in e:
            raise ValueError(f"endpoint {e!r} is not of the form PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if options.config_file is not None:
        path = Path(options.config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config file {path} does not exist")
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config file {path}: {exc}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tcp/so_rcvbuf", str(RECEIVE_BUFFER))
        conf.insert_json5("transport/shared_memory/enabled", "false")  # the module docstring says why
    # Without an explicit list a peer listens on every interface: the embedded
    # default always sets it, so that a run stays on the endpoints it was given.
    if options.config_file is None or options.listen:
        conf.insert_json5("listen/endpoints", _json_list(options.listen))
    if options.connect:
        conf.insert_json5("connect/endpoints", _json_list(options.connect))
    return conf


@dataclass(frozen=True, slots=True)
class Delivery:
    """A message received on the subscription."""

    key: str
    """The key it was published on."""
    payload: bytes
    """Its bytes."""


class Inbound(msgspec.Struct, frozen=True, gc=False):
    """A message of the run received on the subscription (a ``MessageTransport``'s), checked."""

    key: str
    """The key it was published on."""
    message: Message
    """The message, decoded and checked against its envelope."""


@dataclass(frozen=True, slots=True)
class Presence:
    """A liveliness token of the watched expression appeared or disappeared."""

    key: str
    """The token's key."""
    alive: bool
    """True when it appeared, False when it went away."""


@dataclass(frozen=True, slots=True)
class Wakeup:
    """An event a process posted to its own queue (``ZenohTransport.post``), e.g. from a signal handler."""

    what: str
    """What happened."""


class TransportClosed(Exception):
    """recv on a transport whose session has closed."""


def wake_key(subscribe: str) -> str:
    """A concrete key that the key expression subscribe matches (each wildcard chunk becomes ``wake``)."""
    return re.sub(r"\*\*|\*", "wake", subscribe)


class _Alarm:
    """A thread that calls wake() once the main thread's deadline has passed, or when rung.

    ``arm(at)`` costs the caller an attribute write unless at is earlier than
    the alarm's own next look (then one notify): deadlines mostly move
    forward, so the alarm wakes about once per timeout, not once per
    message. A deadline the caller no longer waits for may still fire: the
    caller takes that wake for what it is, a look at the clock. ``ring``
    wakes the caller now: for a zenoh callback, which should not call zenoh
    itself (with the wake put from inside the liveliness callback, a token
    was lost for good after a long stop in 3 runs of tests/test_lease.py in
    17, against 1 in 15 without it)."""

    def __init__(self, wake):
        self._wake = wake
        self._cond = threading.Condition(threading.Lock())
        self._at: float | None = None  # the caller's deadline (monotonic), None: none
        self._looks_at = math.inf  # when this thread looks next (unlocked reads are only a hint)
        self._ringing = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="zenoh-alarm", daemon=True)
        self._thread.start()

    def arm(self, at: float | None) -> None:
        """Wake the caller at monotonic time at (None: never)."""
        self._at = at
        if at is not None and at < self._looks_at:
            with self._cond:
                self._cond.notify()

    def ring(self) -> None:
        """Wake the caller as soon as this thread runs (never from a signal handler: it takes a lock)."""
        with self._cond:
            self._ringing = True
            self._cond.notify()

    def _due(self) -> bool:
        """Wait, the lock held, until a wake is due; False once closed."""
        while not self._closed:
            at, now = self._at, time.monotonic()
            if self._ringing or (at is not None and now >= at):
                self._ringing = False
                if at is not None and now >= at:
                    self._at = None
                self._looks_at = math.inf
                return True
            self._looks_at = math.inf if at is None else at
            if self._at == at:  # not armed again while this thread chose its look
                self._cond.wait(None if at is None else at - now)
        return False

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._due():
                    return
            self._wake()  # without the lock: a full FIFO holds the put, and the caller must still arm

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)


class ZenohTransport:
    """One zenoh session of one process carrying bytes: subscribe to one key expression, publish to any.

    With a seal, what it sends is sealed and what it takes is opened: ``recv``
    returns the bodies of this run's fresh envelopes, and counts the refused
    ones in ``rejected`` (an observer of a run, the coordinator's telemetry)."""

    def __init__(self, options: ZenohOptions, subscribe: str, *, watch: str | None = None,
                 token: str | None = None, queue_size: int = QUEUE_SIZE, seal: Seal | None = None,
                 impairment: Impairment | None = None):
        self._seal = seal
        self.rejected: Counter[str] = Counter()
        """Received envelopes refused, by reason (protocol.envelope.REASONS)."""
        self._options = options
        self._conf = zenoh_config(options)
        self._declared = (subscribe, watch, token, queue_size)
        self._only_key = None if "*" in subscribe or "$" in subscribe else subscribe
        """The one key a subscription without wildcards receives on (its samples' keys need not be read)."""
        self.lease = int(self._conf.get_json("transport/link/tx/lease")) / 1e3
        """Seconds of silence after which a peer closes its links with this session (zenoh's link lease)."""
        self._events: collections.deque = collections.deque()  # Presence and Wakeup, taken before the FIFO
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()  # publishers are declared by the main and the impairment thread
        self._closed = False
        self._threads = []
        self.impairment = impairment if impairment is not None and impairment.active else None
        """The impairment on sends marked impaired (None: none); its counters say what it did."""
        self._due = threading.Condition()
        self._alarm = _Alarm(self._wake)  # before the watch: its history calls back at once
        try:
            self._open()
        except BaseException:
            self._alarm.close()
            raise
        if self.impairment is not None:
            t = threading.Thread(target=self._impaired_sender, name="zenoh-impaired", daemon=True)
            t.start()
            self._threads.append(t)

    def _open(self) -> None:
        """Open the session and make this transport's declarations on it (ConnectionError if it cannot open)."""
        subscribe, watch, token, queue_size = self._declared
        try:
            session = zenoh.open(self._conf)
        except zenoh.ZError as exc:
            raise ConnectionError(f"cannot open a zenoh session ({self._options}): {exc}") from None
        try:
            self._sub = session.declare_subscriber(subscribe, zenoh.handlers.FifoChannel(queue_size))
            self._waker = session.declare_publisher(
                wake_key(subscribe), express=True, congestion_control=zenoh.CongestionControl.DROP,
                allowed_destination=zenoh.Locality.SESSION_LOCAL)
            if watch is not None:
                # Rare events: on the side queue from zenoh's own thread, then a ring.
                session.liveliness().declare_subscriber(watch, zenoh.handlers.Callback(
                    self._presence, indirect=False), history=True)
            self._token = session.liveliness().declare_token(token) if token is not None else None
        except BaseException:
            session.close()
            raise
        self._session = session

    def reopen(self) -> None:
        """Close the session and open a new one with the same declarations (the main thread's call).

        For a process whose links lapsed and whose peers' tokens do not come
        back (docs/explanation/faults.md): a new session links afresh, and its watch's
        history says who is there. Messages in flight to the old one are lost."""
        with self._lock:
            old, self._publishers = self._session, {}
        old.close()
        self._open()

    def _delivery(self, sample) -> Delivery | None:
        """The sample's bytes (with a seal: its envelope's body), or None for a wake or a refused envelope."""
        data = sample.payload.to_bytes()
        if not data:
            return None  # a wake (no message of the runtime is empty)
        key = self._only_key or str(sample.key_expr)
        if self._seal is None:
            return Delivery(key, data)
        try:
            return Delivery(key, self._seal.open(data, key))
        except ProtocolError as exc:
            self._refused(key, exc, len(data))
            return None

    def _refused(self, key: str, exc: ProtocolError, size: int) -> None:
        """A delivery of size bytes on key did not pass (exc says why): counted, and the first ones logged."""
        self.rejected[exc.reason] += 1
        total = self.rejected.total()
        if total <= LOGGED_REJECTS:
            log.warning("rejected a message on %s: %s: %s (%d so far)", key, exc.reason, exc, total)

    def _wake(self) -> None:
        try:
            self._waker.put(b"")
        except zenoh.ZError:
            pass  # the session closed: recv says so itself

    # -- sending ---------------------------------------------------------------
    def _publisher(self, key: str, always: bool = False) -> zenoh.Publisher | None:
        """key's declared publisher; None once MAX_PUBLISHERS are (always: declared whatever the count)."""
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None and (always or len(self._publishers) < MAX_PUBLISHERS):
                    pub = self._session.declare_publisher(
                        key, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
                    self._publishers[key] = pub
        return pub

    def _put(self, key: str, data: bytes) -> None:
        pub = self._publisher(key)
        if pub is None:
            self._session.put(key, data, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            pub.put(data)

    def send(self, key: str, data: bytes, *, impaired: bool = False) -> None:
        """Publish data on key (sealed, with a seal); through the impairment if impaired."""
        self._dispatch(key, data if self._seal is None else self._seal.seal(data, key), None, impaired)

    def _dispatch(self, key: str, data: bytes, note, impaired: bool) -> None:
        """Put data on key now, or hand it to the impairment; note goes to ``_sent`` once it is on the wire."""
        if impaired and self.impairment is not None:
            with self._due:
                self.impairment.send((key, data, note), time.monotonic())
                self._due.notify()
            return
        self._put(key, data)
        self._sent(note, len(data))

    def _sent(self, note, size: int) -> None:
        """A put of size bytes is on the wire (a MessageTransport counts it)."""

    def _impaired_sender(self) -> None:
        """Put impaired messages on the wire when they are due, in the impairment's order."""
        while True:
            with self._due:
                if self._closed:
                    return
                now = time.monotonic()
                batch = self.impairment.due(now)
                if not batch:
                    at = self.impairment.next_due()
                    self._due.wait(None if at is None else max(0.0, at - now))
                    continue
            for key, data, note in batch:
                try:
                    self._put(key, data)
                except zenoh.ZError:
                    return  # the session closed under us
                self._sent(note, len(data))

    def alive(self, key: str, timeout: float) -> bool:
        """Whether a liveliness token matching key answers a query within timeout seconds.

        A question to the network, not the watch's word: after a process's
        links lapsed and came back, its watch does not always see a token
        return (about 1 run in 15 of tests/test_lease.py). When the query
        does not find it either, ``reopen`` is what is left."""
        try:
            return any(reply.ok is not None for reply in self._session.liveliness().get(key, timeout=timeout))
        except zenoh.ZError:
            return False  # the session closed

    def matched(self, key: str) -> bool:
        """Whether some subscriber matches key now (no wait)."""
        return self._publisher(key, always=True).matching_status.matching

    def wait_matching(self, key: str, timeout: float) -> bool:
        """Wait until some subscriber matches key; False on timeout."""
        pub = self._publisher(key, always=True)
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    # -- receiving -------------------------------------------------------------
    def _presence(self, sample) -> None:
        """The liveliness watch's callback, on zenoh's thread: a side-queue entry and a ring, no zenoh call."""
        self._events.append(Presence(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        self._alarm.ring()

    def post(self, what: str) -> None:
        """Put a Wakeup(what) before anything else recv returns; safe in a signal handler (no lock taken)."""
        self._events.append(Wakeup(what))
        self._wake()

    def recv(self, timeout: float | None) -> Delivery | Inbound | Presence | Wakeup | None:
        """The next delivery, presence change or wakeup; None after timeout seconds; TransportClosed once closed."""
        now = None if timeout is None else time.monotonic()
        deadline = None if now is None else now + timeout
        while True:
            if self._events:
                return self._events.popleft()
            try:
                # A wait armed and then a blocking pull, which returns at once when something is queued: one
                # call into zenoh per message instead of a try first (an alarm armed for nothing is harmless).
                if deadline is not None and now >= deadline:
                    sample = self._sub.try_recv()
                    if sample is None:
                        return None
                else:
                    self._alarm.arm(deadline)
                    sample = self._sub.recv()
            except zenoh.ZError:
                raise TransportClosed("the zenoh session is closed") from None
            item = self._delivery(sample)
            if item is not None:
                return item
            if deadline is not None:
                now = time.monotonic()

    # -- lifetime --------------------------------------------------------------
    def close(self) -> None:
        """Close the session (and so the channel and the token) and stop this transport's threads."""
        if self._closed:
            return
        with self._due:
            self._closed = True
            self._due.notify()
        self._alarm.close()
        self._session.close()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class MessageTransport(ZenohTransport):
    """The session of one process of a run: its messages sealed by ``seal``, checked as they come, counted.

    ``send(key, msg)`` encodes and seals msg and puts it on key; ``recv``
    returns ``Inbound`` for a message that passed ``protocol.messages.open_message``
    and drops (and counts in ``rejected``) what did not. ``send_body`` seals
    and puts bytes that are no protocol message (a watched run's telemetry)."""

    def __init__(self, options: ZenohOptions, subscribe: str, *, seal: Seal, watch: str | None = None,
                 token: str | None = None, queue_size: int = QUEUE_SIZE, impairment: Impairment | None = None):
        self.wire = WireCount(shared=impairment is not None and impairment.active)
        """Messages and bytes this session put and took off the wire (written by its process at exit)."""
        super().__init__(options, subscribe, watch=watch, token=token, queue_size=queue_size, seal=seal,
                         impairment=impairment)

    def send(self, key: str, msg: Message, *, impaired: bool = False) -> None:
        """Publish msg, sealed, on key; through the impairment if impaired."""
        data, payload = seal_message(self._seal, msg, key)
        self._dispatch(key, data, (msg.kind, int(getattr(msg, "episode", NO_EPISODE)), payload), impaired)

    def send_body(self, key: str, body: bytes, kind: str) -> None:
        """Publish body, sealed, on key: bytes that are no protocol message, counted under kind."""
        self._dispatch(key, self._seal.seal(body, key), (kind, NO_EPISODE, len(body)), False)

    def _sent(self, note, size: int) -> None:
        self.wire.sent(*note, size)

    def _delivery(self, sample) -> Inbound | None:
        """The sample's message, or None for a wake or a refused envelope."""
        data = sample.payload.to_bytes()
        if not data:
            return None  # a wake
        key = self._only_key or str(sample.key_expr)
        try:
            msg = open_message(self._seal, data, key)
        except ProtocolError as exc:
            self.wire.refused(len(data))
            self._refused(key, exc, len(data))
            return None
        self.wire.received(msg.kind, getattr(msg, "episode", NO_EPISODE), len(data) - self._seal.overhead, len(data))
        return Inbound(key, msg)
