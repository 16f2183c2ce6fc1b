"""The sealed envelope every message of a run travels in: run id + MAC + message bytes.

Core objects: ``Seal`` (one run's sealing: ``seal(body)`` and ``open(data)``),
``run_key`` (the run's secret from the environment, ``RUN_KEY_ENV``) and
``REASONS`` (the reasons ``open`` rejects with).

Wire form: ``MAGIC`` (3 bytes), the run id's length (1 byte), the run id
(ASCII), a 16-byte keyed BLAKE2b tag over (run id, body), then the body (a
``protocol.messages`` message). ``open`` checks, in
this order, size (``MAX_PAYLOAD`` plus the header), form, run id and tag,
and raises ``ProtocolError`` with ``reason`` set to one of ``REASONS``:
the receiving process counts that reason and drops the message.

Why a MAC: the keys of a run are visible to anyone on the zenoh network
(the run id is in every key), and a well-formed message with a forged
sender id, episode and round would be taken by an exchange core as a
neighbour's share. The run key is a secret the launcher draws per run and
hands to its children in the environment (never on a command line, which
other users can read); without it a process falls back to a key derived from
the run id, which still separates runs but authenticates nothing (a warning
says so). Liveliness tokens carry no payload and are not authenticated.
"""

import hashlib
import hmac
import os

from protocol.errors import MAX_PAYLOAD, ProtocolError

MAGIC = b"DG\x01"
TAG_BYTES = 16
RUN_KEY_ENV = "DGAPS_RUN_KEY"
"""Environment variable holding the run key, hex."""
REASONS = ("oversized", "malformed envelope", "foreign run", "forged")
"""Why ``Seal.open`` rejects: too big, not an envelope, another run's, wrong tag (no run key)."""


def run_key(run_id: str) -> tuple[bytes, bool]:
    """(key, authenticated): the run key from RUN_KEY_ENV, else one derived from the run id."""
    text = os.environ.get(RUN_KEY_ENV)
    if text:
        try:
            key = bytes.fromhex(text)
        except ValueError:
            raise ValueError(f"{RUN_KEY_ENV} must be hex digits") from None
        if not 16 <= len(key) <= 64:
            raise ValueError(f"{RUN_KEY_ENV} must be 16 to 64 bytes (32 to 128 hex digits), got {len(key)}")
        return key, True
    return hashlib.blake2b(run_id.encode(), person=b"dgaps-run-id").digest()[:32], False


def _rejected(reason: str, text: str) -> ProtocolError:
    exc = ProtocolError(text)
    exc.reason = reason
    return exc


class Seal:
    """Seal and open the messages of run ``run_id`` with ``key``."""

    def __init__(self, run_id: str, key: bytes):
        rid = run_id.encode("ascii")
        if not 0 < len(rid) < 256:
            raise ValueError(f"run id {run_id!r} must be 1 to 255 ASCII characters")
        self.run_id = run_id
        self._head = MAGIC + bytes([len(rid)]) + rid
        self._key = key

    def _tag(self, rid: bytes, body: bytes) -> bytes:
        h = hashlib.blake2b(key=self._key, digest_size=TAG_BYTES)
        h.update(bytes([len(rid)]) + rid)
        h.update(body)
        return h.digest()

    def seal(self, body: bytes) -> bytes:
        """The envelope of body."""
        return self._head + self._tag(self._head[len(MAGIC) + 1:], body) + body

    def open(self, data: bytes) -> bytes:
        """The body of an envelope of this run; ProtocolError (with .reason) otherwise."""
        if len(data) > MAX_PAYLOAD + 512:
            raise _rejected("oversized", f"{len(data)} bytes exceeds MAX_PAYLOAD")
        if len(data) < len(MAGIC) + 1 or data[:len(MAGIC)] != MAGIC:
            raise _rejected("malformed envelope", "no envelope header")
        n = data[len(MAGIC)]
        start = len(MAGIC) + 1
        if len(data) < start + n + TAG_BYTES:
            raise _rejected("malformed envelope", "envelope cut short")
        rid = bytes(data[start:start + n])
        if rid != self._head[start:]:
            raise _rejected("foreign run", f"run id {rid[:64]!r} is not this run's")
        tag = data[start + n:start + n + TAG_BYTES]
        body = bytes(data[start + n + TAG_BYTES:])
        if not hmac.compare_digest(tag, self._tag(rid, body)):
            raise _rejected("forged", "the tag does not match (not sealed with this run's key)")
        return body
