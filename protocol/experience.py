"""Exact codecs for one module's episode experience (docs/reference/protocol.md).

Core objects: ``SCHEMES`` and ``encode`` / ``decode`` (payload bytes <-> a
256 x 9 float64 count table C[o, a]), ``merge_halve`` (the thesis's pairwise
merge of two ``rle`` payloads), ``counts_from_history``, ``cost`` and
``scheme_of``, and ``warm_kernels``. The bit-level work is done by the
compiled kernels of ``protocol.experience_kernels``; this module checks our
own input (``MisuseError``) and turns the kernels' error codes into
``ProtocolError`` messages.

Input to ``encode`` is either a history (T x 2 integer array of (o, a) rows)
or a count table (256 x 9, finite, 0 <= count < 2**53, possibly fractional).
``history`` and ``sorted`` keep time order, so they need a history; the other
schemes take either (a history is counted first).

Every payload starts with one tag byte, ``VERSION << 4 | scheme id`` (dense
0x11, sparse 0x12, history 0x13, sorted 0x14, rle 0x15). Schemes that carry
counts follow it with one count-mode byte for the whole payload: 0..63 means
every count is ``n / 2**mode`` with n a non-negative integer below 2**53
(mode 0: plain integer counts; mode 1: counts halved once by a merge, ...),
written compactly; 0xFF means every count is a big-endian float64. The
encoder picks the smallest integer mode that is exact, else float64, and
float64 also where it is shorter (deeply halved counts need 40+ bit
integers), so any count table round-trips bit for bit. Layouts (``varint`` = unsigned LEB128;
``gamma(n)`` = Elias gamma code of n >= 1, i.e. bit_length(n) - 1 zero bits
then n in binary; bit fields are MSB first, zero-padded to a whole byte):

- dense:   tag, mode, 2304 counts in (o, a) row-major order, each a varint
           (integer modes) or float64 (mode 0xFF).
- sparse:  tag, mode, varint E, then E entries (u8 o, u8 a, count as in
           dense), strictly ascending in (o, a), counts > 0.
- history: tag, varint T, T bytes o_t, then ceil(T/2) bytes holding the a_t
           as 4-bit symbols, high nibble first (12 bits per decision).
- sorted:  tag, varint K, then bits: per observation (strictly ascending)
           o:8, gamma(L), and its L actions a:4 in time order.
- rle:     tag, mode, varint K, then bits: per observation (strictly
           ascending) o:8, gamma(R) with R in 1..9 runs, then per run (action
           strictly ascending) a:4 and its count: gamma(n) (integer modes) or
           float64:64 (mode 0xFF).

Gamma codes suit the counts of one episode, mostly 1-3 (1 bit for a count of
one). Decoders accept only well-formed payloads and raise ``ProtocolError``
for anything else: unknown tag or version, truncation, trailing bytes,
nonzero padding, observation or action out of range, order violations, zero,
negative, non-finite or too large counts.
"""

import numpy as np

from protocol import experience_kernels as K
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.experience_kernels import CELLS as _CELLS, N_ACTIONS, N_OBSERVATIONS, TABLE_SHAPE

VERSION = 1
SCHEMES = ("dense", "sparse", "history", "sorted", "rle")

_SCHEME_ID = {name: i + 1 for i, name in enumerate(SCHEMES)}  # the kernels' scheme ids
_TAG = {name: (VERSION << 4) | sid for name, sid in _SCHEME_ID.items()}
_SCHEME_OF_TAG = {tag: name for name, tag in _TAG.items()}


# --------------------------------------------------------------------------
# Public API


def encode(counts_or_history, scheme: str) -> bytes:
    """Encode an experience in ``scheme``; raises MisuseError on bad input."""
    if scheme not in SCHEMES:
        raise MisuseError(f"unknown experience scheme {scheme!r}; expected one of {SCHEMES}")
    arr = np.asarray(counts_or_history)
    if scheme in ("history", "sorted"):
        buf, size = K.encode_history(_as_history(arr), _SCHEME_ID[scheme])
    else:
        flat = counts_from_history(arr).ravel() if _looks_like_history(arr) else _as_counts(arr)
        buf, size, error = K.encode_counts(flat, _SCHEME_ID[scheme])
        if error == K.BAD_NONFINITE:
            raise MisuseError("counts must be finite")
        if error == K.BAD_RANGE:
            raise MisuseError("counts must lie in 0 <= count < 2**53")
    if size > MAX_PAYLOAD:
        raise MisuseError(f"{scheme} payload of {size} bytes exceeds MAX_PAYLOAD")
    return buf[:size].tobytes()


def decode(data) -> np.ndarray:
    """Decode any scheme's payload to a 256 x 9 float64 count table."""
    data = _checked_payload(data)
    return _decode(data, _scheme(data)).reshape(TABLE_SHAPE)


def scheme_of(data) -> str:
    """The scheme named by a payload's tag byte (the payload is not validated)."""
    return _scheme(_checked_payload(data))


def merge_halve(a, b) -> bytes:
    """The thesis's merge of two rle payloads: align, combine, re-sort, halve.

    Decoding the result gives exactly (decode(a) + decode(b)) / 2.
    """
    tables = []
    for name, data in (("first", a), ("second", b)):
        data = _checked_payload(data)
        if _scheme(data) != "rle":
            raise ProtocolError(f"merge_halve: {name} payload is {_scheme(data)}, expected rle")
        tables.append(_decode(data, "rle"))
    # Aligning by (o, a) is adding the tables; a count halved below the
    # smallest subnormal becomes zero and is dropped, as rle drops zeros.
    buf, size, _ = K.encode_counts((tables[0] + tables[1]) / 2, _SCHEME_ID["rle"])
    return buf[:size].tobytes()


def counts_from_history(history) -> np.ndarray:
    """C[o, a]: how often action a was chosen in observation o (256 x 9 float64)."""
    h = _as_history(np.asarray(history))
    flat = np.bincount(h[:, 0] * N_ACTIONS + h[:, 1], minlength=_CELLS)
    return flat.astype(np.float64).reshape(TABLE_SHAPE)


class WireBytes:
    """A field's payload bytes beside the 256 x 9 table they hold (read-only: every holder of the message shares
    it): equal to another of its class, or to bytes, with the same bytes; hashed and sized as its bytes."""

    __slots__ = ("data", "table")

    def __init__(self, data: bytes, table: np.ndarray):
        table.flags.writeable = False
        self.data = data
        """The payload's bytes (the wire's)."""
        self.table = table
        """The 256 x 9 float64 table they decode to."""

    def __eq__(self, other):
        if isinstance(other, type(self)):
            return self.data == other.data
        if isinstance(other, bytes):
            return self.data == other
        return NotImplemented

    def __hash__(self):
        return hash(self.data)

    def __len__(self):
        return len(self.data)


class Payload(WireBytes):
    """An experience payload and the count table it holds: the value of a message's experience field.

    ``Payload.of`` makes a sender's own (its table kept, the bytes never
    decoded); ``Payload.read`` a received one (the bytes decoded once,
    ProtocolError if invalid). Equal to another payload, or to bytes, with
    the same bytes. The table is read-only: every holder of the message
    shares it."""

    __slots__ = ()

    @property
    def counts(self) -> np.ndarray:
        """Its 256 x 9 float64 count table."""
        return self.table

    @classmethod
    def of(cls, counts_or_history, scheme: str) -> "Payload":
        """Our own experience in ``scheme``: ``encode``'s bytes and the table they decode to (MisuseError on bad input)."""
        arr = np.asarray(counts_or_history)
        data = encode(arr, scheme)
        # Every scheme gives back exactly the table encoded, -0.0 as +0.0 (the codecs' zeros).
        table = counts_from_history(arr) if _looks_like_history(arr) else np.asarray(arr, dtype=np.float64) + 0.0
        return cls(data, table)

    @classmethod
    def read(cls, data) -> "Payload":
        """A received payload, decoded and checked (ProtocolError naming the problem)."""
        data = _checked_payload(data)
        return cls(data, _decode(data, _scheme(data)).reshape(TABLE_SHAPE))

    def __repr__(self):
        return f"Payload({len(self.data)} bytes, {_SCHEME_OF_TAG.get(self.data[:1][0] if self.data else 0, '?')})"


def cost(scheme: str, counts_or_history) -> int:
    """Payload size in bytes of ``counts_or_history`` encoded in ``scheme``."""
    return len(encode(counts_or_history, scheme))


def warm_kernels() -> None:
    """Load the compiled codec kernels now (from numba's cache), not at the first payload."""
    history = np.zeros((1, 2), dtype=np.int64)
    for scheme in SCHEMES:
        decode(encode(history, scheme))


# --------------------------------------------------------------------------
# Input checks (our own data: MisuseError)


def _looks_like_history(arr: np.ndarray) -> bool:
    return arr.ndim == 2 and arr.shape[1] == 2


def _as_history(arr: np.ndarray) -> np.ndarray:
    if not _looks_like_history(arr):
        raise MisuseError(f"history must be a T x 2 array of (o, a) rows, got shape {arr.shape}")
    if arr.dtype.kind not in "iu" and arr.size:
        raise MisuseError(f"history must hold integers, got dtype {arr.dtype}")
    h = np.ascontiguousarray(arr, dtype=np.int64)
    if h.size and not (0 <= h[:, 0].min() and h[:, 0].max() < N_OBSERVATIONS):
        raise MisuseError("history: observation outside 0..255")
    if h.size and not (0 <= h[:, 1].min() and h[:, 1].max() < N_ACTIONS):
        raise MisuseError("history: action outside 0..8")
    return h


def _as_counts(arr: np.ndarray) -> np.ndarray:
    """The table as 2304 contiguous float64 (the kernel checks finiteness and range)."""
    if arr.shape != TABLE_SHAPE:
        raise MisuseError(f"counts must be a 256 x 9 table (or a T x 2 history), got shape {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise MisuseError(f"counts must be numeric, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float64).ravel()


# --------------------------------------------------------------------------
# Decoding (peer data: ProtocolError only)


def _checked_payload(data) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MisuseError(f"experience payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD:
        raise ProtocolError(f"experience payload of {len(data)} bytes exceeds MAX_PAYLOAD")
    data = bytes(data)
    if not data:
        raise ProtocolError("experience payload is empty")
    return data


def _scheme(data: bytes) -> str:
    tag = data[0]
    if tag in _SCHEME_OF_TAG:
        return _SCHEME_OF_TAG[tag]
    if tag & 0x0F and (tag & 0x0F) <= len(SCHEMES):
        raise ProtocolError(f"experience version {tag >> 4}, expected {VERSION}")
    raise ProtocolError(f"experience: unknown scheme tag 0x{tag:02x}")


def _decode(data: bytes, scheme: str) -> np.ndarray:
    """The 2304 counts of a payload whose tag names ``scheme``."""
    flat = np.zeros(_CELLS)
    code, a, b, c, f = K.decode(np.frombuffer(data, dtype=np.uint8), flat)
    if code != K.OK:
        raise ProtocolError(f"{scheme}: {_problem(code, a, b, c, f, zero_ok=scheme == 'dense')}")
    return flat


def _problem(code: int, a: int, b: int, c: int, f: float, zero_ok: bool) -> str:
    """The text of a decoder error code, from its details (see protocol.experience_kernels)."""
    if code == K.E_TRUNCATED:
        return "truncated"
    if code == K.E_VARINT:
        return "varint longer than 9 bytes"
    if code == K.E_GAMMA:
        return "gamma code longer than 64 bits"
    if code == K.E_TRAILING:
        return f"{a} trailing bytes"
    if code == K.E_PADDING:
        return "nonzero padding bits"
    if code == K.E_MODE:
        return f"unknown count mode 0x{a:02x}"
    if code == K.E_COUNT:
        return f"count {f!r} outside {'[0' if zero_ok else '(0'}, 2**53)"
    if code == K.E_BIG_VARINT:
        return f"count {a} / 2**{c} has n >= 2**53"
    if code == K.E_BIG_GAMMA:
        return f"count {(1 << a) + b} / 2**{c} has n >= 2**53"
    if code == K.E_ACTION:
        return f"action {a} outside 0..8"
    if code == K.E_OBS_ORDER:
        return f"observation {a} after {b} (not strictly ascending)"
    if code == K.E_ACTION_ORDER:
        return f"action {a} after {b} (not strictly ascending)"
    if code == K.E_ENTRY_ORDER:
        return f"entry ({a}, {b}) not strictly after the previous one"
    if code == K.E_ENTRIES:
        return f"{a} entries, at most {_CELLS}"
    if code == K.E_OBSERVATIONS:
        return f"{a} observations, at most {N_OBSERVATIONS}"
    if code == K.E_RUNS:
        return f"{(1 << a) + b} runs for observation {c}, at most {N_ACTIONS}"
    if code == K.E_HISTORY_LENGTH:
        return f"{a} bytes for T={b}, expected {b + (b + 1) // 2}"
    if code == K.E_NIBBLE:
        return "nonzero padding nibble"
    raise AssertionError(f"unknown decoder error code {code}")
