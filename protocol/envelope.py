"""The sealed envelope every message of a run travels in: run id, sender, sequence, MAC, message bytes.

Core objects: ``Seal`` (one process's sealing in one run: ``seal(body,
key)`` and ``open(data, key)``), ``stamp_of`` (who sent an envelope, as its
header claims: for tools that watch a run), ``run_key`` (the run's secret
from the environment, ``RUN_KEY_ENV``), ``parse_run_key`` (the hex form's
check), ``REASONS`` (the reasons ``open`` rejects with) and ``WINDOW``.

Wire form: ``MAGIC`` (3 bytes), the run id's length (1 byte), the run id
(ASCII), the sender (4 bytes, signed big-endian: a module id, -1 the
coordinator), the sender's incarnation (8 bytes: microseconds since the
epoch when its process made its Seal), its sequence number (8 bytes, 0, 1,
2, ... over everything it sends), a 16-byte keyed BLAKE2b tag over (run id,
the zenoh key the message is published on, sender, incarnation, sequence,
body), then the body (a ``protocol.messages`` message). ``open`` checks,
in this order, size (``MAX_PAYLOAD`` plus the header), form, run id, tag,
then freshness, and raises ``ProtocolError``
with ``reason`` set to one of ``REASONS``: the receiving process counts that
reason and drops the message.

Why a MAC: the keys of a run are visible to anyone on the zenoh network
(the run id is in every key), and a well-formed message with a forged
sender id, episode and round would be taken by an exchange core as a
neighbour's share. The run key is a secret the launcher draws per run and
hands to its children in the environment (never on a command line, which
other users can read); without it a process falls back to a key derived from
the run id, which still separates runs but authenticates nothing (a warning
says so). Liveliness tokens carry no payload and are not authenticated.

Why a sequence: a genuine envelope captured off the network and published
again later has a valid tag; taken again, an old ``Neighbours`` would cut a
module's faces in the middle of an exchange (``dgaps fuzz`` found exactly
that). Each receiver keeps, per sender, the newest incarnation it heard and
a window of the last ``WINDOW`` sequence numbers of it: a number seen
before, or older than the window, is ``replayed``; the impairment's
reordering and delays stay well inside the window. The tag covers the key,
so a message cannot be moved to a receiver it was not sent to. A restarted
process has a later incarnation: its first message supersedes the old
incarnation at every receiver (a restart is not a replayer of itself), and
from then on the old incarnation's messages are ``old incarnation``. A
sender's first message is taken at any sequence number (a receiver that
starts late has missed the ones before). The incarnation is the wall clock,
so a clock stepped back by more than the time between a kill and the
restart would make the new process look old (its messages are then refused
and it does not rejoin).
"""

import hashlib
import hmac
import itertools
import os
import struct
import time

from protocol.errors import MAX_PAYLOAD, ProtocolError

MAGIC = b"DG\x02"
TAG_BYTES = 16
_STAMP = struct.Struct(">iQQ")  # sender, incarnation, sequence
RUN_KEY_ENV = "DGAPS_RUN_KEY"
"""Environment variable holding the run key, hex."""
REASONS = ("oversized", "malformed envelope", "foreign run", "forged", "replayed", "old incarnation")
"""Why ``Seal.open`` rejects: too big, not an envelope, another run's, wrong tag, seen before, a dead process's."""
WINDOW = 4096
"""Sequence numbers per sender a receiver remembers (older ones count as replayed)."""
_MASK = (1 << WINDOW) - 1
MAX_OVERHEAD = 512
"""Bytes an envelope may add to a body of at most MAX_PAYLOAD."""
MAX_PREFIXES = 1024
"""Zenoh keys whose part of the tag's input a Seal keeps (a process seals and opens on a few)."""


def parse_run_key(text: str, where: str = RUN_KEY_ENV) -> bytes:
    """The key written as hex in text (from `where`: the variable or a key file); ValueError if unusable."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError(f"{where} must be hex digits") from None
    if not 16 <= len(key) <= 64:
        raise ValueError(f"{where} must be 16 to 64 bytes (32 to 128 hex digits), got {len(key)}")
    return key


def run_key(run_id: str) -> tuple[bytes, bool]:
    """(key, authenticated): the run key from RUN_KEY_ENV, else one derived from the run id."""
    text = os.environ.get(RUN_KEY_ENV)
    if text:
        return parse_run_key(text), True
    return hashlib.blake2b(run_id.encode(), person=b"dgaps-run-id").digest()[:32], False


def stamp_of(data: bytes) -> tuple[int, int, int] | None:
    """(sender, incarnation, sequence) as data's header says, unauthenticated; None if it is no envelope."""
    if len(data) < len(MAGIC) + 1 or data[:len(MAGIC)] != MAGIC:
        return None
    at = len(MAGIC) + 1 + data[len(MAGIC)]
    if len(data) < at + _STAMP.size:
        return None
    return _STAMP.unpack(data[at:at + _STAMP.size])


def _rejected(reason: str, text: str) -> ProtocolError:
    exc = ProtocolError(text)
    exc.reason = reason
    return exc


class _Window:
    """What a receiver remembers of one sender: its incarnation, newest sequence number, the ones seen."""

    __slots__ = ("incarnation", "top", "seen")

    def __init__(self, incarnation: int, seq: int):
        self.incarnation, self.top, self.seen = incarnation, seq, 1  # bit k of seen: top - k was taken

    def take(self, seq: int) -> bool:
        """Record seq; False if it was seen before or is older than the window."""
        if seq > self.top:
            gap = seq - self.top
            self.seen = ((self.seen << gap) | 1) & _MASK if gap < WINDOW else 1
            self.top = seq
            return True
        age = self.top - seq
        if age >= WINDOW or self.seen >> age & 1:
            return False
        self.seen |= 1 << age
        return True


class Seal:
    """Seal (as ``sender``) and open the messages of run ``run_id`` with ``key``.

    incarnation: this process's (default: now, in microseconds since the epoch)."""

    def __init__(self, run_id: str, key: bytes, *, sender: int, incarnation: int | None = None):
        rid = run_id.encode("ascii")
        if not 0 < len(rid) < 256:
            raise ValueError(f"run id {run_id!r} must be 1 to 255 ASCII characters")
        self.run_id = run_id
        self.sender = sender
        self.incarnation = time.time_ns() // 1000 if incarnation is None else incarnation
        self._head = MAGIC + bytes([len(rid)]) + rid
        self._rid = rid
        self._mac = hashlib.blake2b(key=key, digest_size=TAG_BYTES)  # keyed once; each tag starts from a copy
        self._prefixes: dict[str, bytes] = {}  # zenoh key -> the tag's input before the stamp
        self._seq = itertools.count()
        self._windows: dict[int, _Window] = {}

    def _tag(self, key: str, stamp: bytes, body: bytes) -> bytes:
        """The tag over (this run's id, key, stamp, body): a run id of another run never gets here."""
        prefix = self._prefixes.get(key)
        if prefix is None:
            k = key.encode()
            prefix = bytes([len(self._rid)]) + self._rid + len(k).to_bytes(4, "big") + k
            if len(self._prefixes) < MAX_PREFIXES:  # a process uses a few keys; a hostile stream many
                self._prefixes[key] = prefix
        h = self._mac.copy()
        h.update(prefix + stamp)
        h.update(body)
        return h.digest()

    def seal(self, body: bytes, key: str) -> bytes:
        """The envelope of body, to be published on the zenoh key ``key``."""
        stamp = _STAMP.pack(self.sender, self.incarnation, next(self._seq))
        return b"".join((self._head, stamp, self._tag(key, stamp, body), body))

    def open(self, data: bytes, key: str) -> bytes:
        """The body of a fresh envelope of this run received on ``key``; ProtocolError (with .reason) otherwise."""
        if len(data) > MAX_PAYLOAD + MAX_OVERHEAD:
            raise _rejected("oversized", f"{len(data)} bytes exceeds MAX_PAYLOAD")
        if len(data) < len(MAGIC) + 1 or data[:len(MAGIC)] != MAGIC:
            raise _rejected("malformed envelope", "no envelope header")
        n = data[len(MAGIC)]
        start = len(MAGIC) + 1
        body_at = start + n + _STAMP.size + TAG_BYTES
        if len(data) < body_at:
            raise _rejected("malformed envelope", "envelope cut short")
        rid = bytes(data[start:start + n])
        if rid != self._rid:
            raise _rejected("foreign run", f"run id {rid[:64]!r} is not this run's")
        stamp = bytes(data[start + n:start + n + _STAMP.size])
        tag = data[body_at - TAG_BYTES:body_at]
        body = bytes(data[body_at:])
        if not hmac.compare_digest(tag, self._tag(key, stamp, body)):
            raise _rejected("forged", "the tag does not match (not sealed with this run's key, or for another key)")
        sender, incarnation, seq = _STAMP.unpack(stamp)
        window = self._windows.get(sender)
        if window is None or incarnation > window.incarnation:
            self._windows[sender] = _Window(incarnation, seq)
        elif incarnation < window.incarnation:
            raise _rejected("old incarnation", f"sender {sender}'s incarnation {incarnation} was succeeded")
        elif not window.take(seq):
            raise _rejected("replayed", f"sender {sender}'s message {seq} was seen before (or is too old)")
        return body
