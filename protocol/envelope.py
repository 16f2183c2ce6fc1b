"""The sealed envelope every message of a run travels in: version, run, stamp, MAC, message bytes.

Core objects: ``PROTOCOL_VERSION``, ``Seal`` (one process's sealing in
one run: ``seal(body, key)``, ``open(data, key)`` and ``open_from(data,
key)``, which says the sender too; ``protocol.messages.seal_message`` and
``open_message`` do the same for messages, the check at the boundary),
``stamp_of`` (who sent an envelope, as its header claims: for tools that
watch a run), ``run_key`` (the run's secret from the environment,
``RUN_KEY_ENV``), ``parse_run_key`` (the hex form's check), ``REASONS``
(the reasons ``open`` and ``open_message`` reject with), ``HEADER`` and
``WINDOW``.

Wire form (docs/reference/protocol.md says what each byte is for): the protocol's
version (1 byte, ``PROTOCOL_VERSION``), the run's mark
(4 bytes, the start of BLAKE2b of the run id: tells another run's message
from a forged one), the sender (4 bytes, signed big-endian: a module id,
-1 the coordinator), the sender's incarnation (8 bytes: microseconds since
the epoch when its process made its Seal), its sequence number (8 bytes, 0,
1, 2, ... over everything it sends), a 16-byte keyed BLAKE2b tag over (the
run id, the zenoh key the message is published on, the 25 bytes before
the tag, body), with an identity (``protocol.identity``) the sender's
64-byte Ed25519 signature of the stamp, the tag and the body, then the body
(a ``protocol.messages`` message). The run id itself is not sent: the key
holds it. ``open`` checks, in this order, size (``MAX_PAYLOAD`` plus the
header), form, run, tag, the signature (with an identity), then freshness;
``protocol.messages.open_message`` then decodes the body and checks that
it names the sender its envelope says; each raises ``ProtocolError`` with
``reason`` set to one of ``REASONS``: the receiving process counts that
reason and drops the message.

Why a MAC: the keys of a run are visible to anyone on the zenoh network
(the run id is in every key), and a well-formed message with a forged
sender id, episode and round would be taken by an exchange core as a
neighbour's share. The run key is a secret the launcher draws per run and
hands to its children in the environment (never on a command line, which
other users can read); without it a process falls back to a key derived from
the run id, which still separates runs but authenticates nothing (a warning
says so). Liveliness tokens carry no payload and are not authenticated.
Why the sender check: the tag proves a process of the run sealed the
message, and the stamp says which one; a body that says it is another's (a
module's Act naming another module, an Observe not from the coordinator)
is refused as ``sender mismatch``.

Why a signature: every process of a run holds the run key, so the tag
cannot tell one process of the run from another, and the stamp is only
what the sealer wrote: a module could seal messages in any other module's
name. With an identity (``dgaps run --sign``) each process signs with a
private key only it holds, and a receiver checks the signature against the
public key of the sender the stamp claims, before the freshness check (so a
forger cannot move another sender's window either): a message that does not
match is ``impersonated``, and no process can speak for another.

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
from protocol.identity import SIGNATURE_BYTES, Identity

PROTOCOL_VERSION = 3
"""The wire protocol's version (the messages' layout and the envelope's): the first byte of every envelope."""

TAG_BYTES = 16
_STAMP = struct.Struct(">B4siQQ")  # version, run mark, sender, incarnation, sequence
_COUNTERS = struct.Struct(">QQ")  # incarnation, sequence
HEADER = _STAMP.size + TAG_BYTES
"""Bytes the envelope adds to every body (41)."""
RUN_KEY_ENV = "DGAPS_RUN_KEY"
"""Environment variable holding the run key, hex."""
REASONS = ("oversized", "malformed envelope", "foreign run", "forged", "impersonated", "replayed", "old incarnation",
           "malformed message", "sender mismatch")
"""Why ``Seal.open`` (the first seven) and ``protocol.messages.open_message`` (all) reject: too big, not an envelope,
another run's, wrong tag, a signature not its sender's, seen before, a dead process's; a body that is no valid
message, one naming another sender."""
WINDOW = 4096
"""Sequence numbers per sender a receiver remembers (older ones count as replayed)."""
_MASK = (1 << WINDOW) - 1
MAX_OVERHEAD = 512
"""Bytes an envelope may add to a body of at most MAX_PAYLOAD."""
MAX_PREFIXES = 1024
"""Zenoh keys whose keyed MAC a Seal keeps (a process seals and opens on a few)."""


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


def run_mark(run_id: str) -> bytes:
    """The 4 bytes that say which run an envelope is of."""
    return hashlib.blake2b(run_id.encode("ascii"), digest_size=4, person=b"dgaps-run-mark").digest()


def stamp_of(data: bytes) -> tuple[int, int, int] | None:
    """(sender, incarnation, sequence) as data's header says, unauthenticated; None if it is no envelope."""
    if len(data) < HEADER or data[0] != PROTOCOL_VERSION:
        return None
    return _STAMP.unpack_from(data)[2:]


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

    incarnation: this process's (default: now, in microseconds since the epoch); identity: sign what it seals
    and take only what its claimed sender signed (``protocol.identity``; None: the tag alone)."""

    def __init__(self, run_id: str, key: bytes, *, sender: int, incarnation: int | None = None,
                 identity: Identity | None = None):
        rid = run_id.encode("ascii")
        if not 0 < len(rid) < 256:
            raise ValueError(f"run id {run_id!r} must be 1 to 255 ASCII characters")
        self.run_id = run_id
        self.sender = sender
        self.incarnation = time.time_ns() // 1000 if incarnation is None else incarnation
        self._mark = run_mark(run_id)
        self._head = _STAMP.pack(PROTOCOL_VERSION, self._mark, sender, 0, 0)[:-_COUNTERS.size]
        self._rid = rid
        self._mac = hashlib.blake2b(key=key, digest_size=TAG_BYTES)  # keyed once; each key's starts from a copy
        self._keyed: dict[str, "hashlib.blake2b"] = {}  # zenoh key -> the MAC fed the run id and that key
        self._seq = itertools.count()
        self._windows: dict[int, _Window] = {}
        self.identity = identity
        self.overhead = HEADER + (0 if identity is None else SIGNATURE_BYTES)
        """Bytes this Seal's envelopes add to a body."""

    def _mac_for(self, key: str):
        """A MAC fed (run id, zenoh key): a run id of another run, or another key, never gives the same tags."""
        mac = self._keyed.get(key)
        if mac is None:
            k = key.encode()
            mac = self._mac.copy()
            mac.update(bytes([len(self._rid)]) + self._rid + len(k).to_bytes(4, "big") + k)
            if len(self._keyed) < MAX_PREFIXES:  # a process uses a few keys; a hostile stream many
                self._keyed[key] = mac
        return mac.copy()

    def _tag(self, key: str, stamp: bytes, body: bytes) -> bytes:
        """The TAG_BYTES that vouch for (stamp, body) on ``key``: the run key's MAC.

        With an identity the sender's signature follows the tag (``seal``; ``open_from`` checks it after the tag)."""
        mac = self._mac_for(key)
        mac.update(stamp)
        mac.update(body)
        return mac.digest()

    def seal(self, body: bytes, key: str) -> bytes:
        """The envelope of body, to be published on the zenoh key ``key``."""
        stamp = self._head + _COUNTERS.pack(self.incarnation, next(self._seq))
        head = stamp + self._tag(key, stamp, body)
        if self.identity is None:
            return head + body
        return b"".join((head, self.identity.sign(head + body), body))

    def open_from(self, data: bytes, key: str) -> tuple[bytes, int]:
        """(body, sender) of a fresh envelope of this run received on ``key``; ProtocolError (with .reason)."""
        if len(data) > MAX_PAYLOAD + MAX_OVERHEAD:
            raise ProtocolError(f"{len(data)} bytes exceeds MAX_PAYLOAD", reason="oversized")
        if len(data) < self.overhead or data[0] != PROTOCOL_VERSION:
            raise ProtocolError("no envelope header of this version" if data[:1] != bytes([PROTOCOL_VERSION])
                                else "envelope cut short", reason="malformed envelope")
        _, mark, sender, incarnation, seq = _STAMP.unpack_from(data)
        if mark != self._mark:
            raise ProtocolError(f"run mark {mark.hex()} is not this run's", reason="foreign run")
        body = data[self.overhead:]
        if not hmac.compare_digest(data[_STAMP.size:HEADER], self._tag(key, data[:_STAMP.size], body)):
            raise ProtocolError("the tag does not match (not sealed with this run's key, or for another key)",
                                reason="forged")
        if self.identity is not None and not self.identity.verify(sender, data[:HEADER] + body,
                                                                  data[HEADER:self.overhead]):
            raise ProtocolError(f"the signature is not sender {sender}'s", reason="impersonated")
        window = self._windows.get(sender)
        if window is None or incarnation > window.incarnation:
            self._windows[sender] = _Window(incarnation, seq)
        elif incarnation < window.incarnation:
            raise ProtocolError(f"sender {sender}'s incarnation {incarnation} was succeeded", reason="old incarnation")
        elif not window.take(seq):
            raise ProtocolError(f"sender {sender}'s message {seq} was seen before (or is too old)", reason="replayed")
        return body, sender

    def open(self, data: bytes, key: str) -> bytes:
        """The body of a fresh envelope of this run received on ``key``; ProtocolError (with .reason) otherwise."""
        return self.open_from(data, key)[0]
