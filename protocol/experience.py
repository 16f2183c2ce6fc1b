"""Exact codecs for one module's episode experience (DESIGN.md section 4).

Core objects: ``SCHEMES`` and ``encode`` / ``decode`` (payload bytes <-> a
256 x 9 float64 count table C[o, a]), ``merge_halve`` (the seed's pairwise
merge of two ``rle`` payloads), ``counts_from_history``, ``cost`` and
``scheme_of``.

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
encoder picks the smallest integer mode that is exact, else float64, so any
count table round-trips bit for bit. Layouts (``varint`` = unsigned LEB128;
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

import struct

import numpy as np

from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError

N_OBSERVATIONS = 256
N_ACTIONS = 9
VERSION = 1
SCHEMES = ("dense", "sparse", "history", "sorted", "rle")
COUNT_LIMIT = 2.0**53  # counts stay below it: beyond, float64 loses integers

_TAG = {name: (VERSION << 4) | (i + 1) for i, name in enumerate(SCHEMES)}
_SCHEME_OF_TAG = {tag: name for name, tag in _TAG.items()}
_FLOAT_MODE = 0xFF
_MAX_SHIFT = 63
_CELLS = N_OBSERVATIONS * N_ACTIONS
_INT_LIMIT = 1 << 53
_F64 = struct.Struct(">d")
_U64 = struct.Struct(">Q")


# --------------------------------------------------------------------------
# Public API


def encode(counts_or_history, scheme: str) -> bytes:
    """Encode an experience in ``scheme``; raises MisuseError on bad input."""
    if scheme not in SCHEMES:
        raise MisuseError(f"unknown experience scheme {scheme!r}; expected one of {SCHEMES}")
    arr = np.asarray(counts_or_history)
    out = bytearray([_TAG[scheme]])
    if scheme == "history":
        _encode_history(out, _as_history(arr))
    elif scheme == "sorted":
        _encode_sorted(out, _as_history(arr))
    else:
        flat = (counts_from_history(arr) if _looks_like_history(arr) else _as_counts(arr)).ravel()
        if scheme == "dense":
            _encode_dense(out, flat)
        else:
            idx = np.flatnonzero(flat)
            (_encode_sparse if scheme == "sparse" else _encode_rle)(out, idx, flat[idx])
    if len(out) > MAX_PAYLOAD:
        raise MisuseError(f"{scheme} payload of {len(out)} bytes exceeds MAX_PAYLOAD")
    return bytes(out)


def decode(data) -> np.ndarray:
    """Decode any scheme's payload to a 256 x 9 float64 count table."""
    data = _checked_payload(data)
    return _DECODERS[_scheme(data)](data)


def scheme_of(data) -> str:
    """The scheme named by a payload's tag byte (the payload is not validated)."""
    return _scheme(_checked_payload(data))


def merge_halve(a, b) -> bytes:
    """The seed's merge of two rle payloads: align, combine, re-sort, halve.

    Decoding the result gives exactly (decode(a) + decode(b)) / 2.
    """
    entries = []
    for name, data in (("first", a), ("second", b)):
        data = _checked_payload(data)
        if _scheme(data) != "rle":
            raise ProtocolError(f"merge_halve: {name} payload is {_scheme(data)}, expected rle")
        entries.append(_decode_rle_entries(data))
    idx = np.concatenate([entries[0][0], entries[1][0]])
    values = np.concatenate([entries[0][1], entries[1][1]])
    # Aligning by (o, a) is one sort; equal keys are combined into one count.
    merged, where = np.unique(idx, return_inverse=True)
    sums = np.zeros(len(merged))
    np.add.at(sums, where, values)
    halved = sums / 2
    keep = halved > 0  # halving the smallest subnormal underflows to zero
    out = bytearray([_TAG["rle"]])
    _encode_rle(out, merged[keep], halved[keep])
    return bytes(out)


def counts_from_history(history) -> np.ndarray:
    """C[o, a]: how often action a was chosen in observation o (256 x 9 float64)."""
    h = _as_history(np.asarray(history))
    flat = np.bincount(h[:, 0] * N_ACTIONS + h[:, 1], minlength=_CELLS)
    return flat.astype(np.float64).reshape(N_OBSERVATIONS, N_ACTIONS)


def cost(scheme: str, counts_or_history) -> int:
    """Payload size in bytes of ``counts_or_history`` encoded in ``scheme``."""
    return len(encode(counts_or_history, scheme))


# --------------------------------------------------------------------------
# Input checks (our own data: MisuseError)


def _looks_like_history(arr: np.ndarray) -> bool:
    return arr.ndim == 2 and arr.shape[1] == 2


def _as_history(arr: np.ndarray) -> np.ndarray:
    if not _looks_like_history(arr):
        raise MisuseError(f"history must be a T x 2 array of (o, a) rows, got shape {arr.shape}")
    if arr.dtype.kind not in "iu" and arr.size:
        raise MisuseError(f"history must hold integers, got dtype {arr.dtype}")
    h = arr.astype(np.int64)
    if h.size and not (0 <= h[:, 0].min() and h[:, 0].max() < N_OBSERVATIONS):
        raise MisuseError("history: observation outside 0..255")
    if h.size and not (0 <= h[:, 1].min() and h[:, 1].max() < N_ACTIONS):
        raise MisuseError("history: action outside 0..8")
    return h


def _as_counts(arr: np.ndarray) -> np.ndarray:
    if arr.shape != (N_OBSERVATIONS, N_ACTIONS):
        raise MisuseError(f"counts must be a 256 x 9 table (or a T x 2 history), got shape {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise MisuseError(f"counts must be numeric, got dtype {arr.dtype}")
    counts = arr.astype(np.float64) + 0.0  # + 0.0 turns -0.0 into 0.0
    if not np.isfinite(counts).all():
        raise MisuseError("counts must be finite")
    if counts.min() < 0 or counts.max() >= COUNT_LIMIT:
        raise MisuseError("counts must lie in 0 <= count < 2**53")
    return counts


def _count_mode(values: np.ndarray) -> int:
    """Smallest shift k with every value * 2**k an integer below 2**53, else float."""
    for k in range(_MAX_SHIFT + 1):
        scaled = np.ldexp(values, k)  # exact: scaling by a power of two
        if scaled.size and scaled.max() >= _INT_LIMIT:
            break
        if (scaled == np.floor(scaled)).all():
            return k
    return _FLOAT_MODE


def _scaled_ints(values: np.ndarray, mode: int) -> list[int]:
    return np.ldexp(values, mode).astype(np.int64).tolist()


# --------------------------------------------------------------------------
# Encoders


def _put_varint(out: bytearray, n: int) -> None:
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)


class _BitWriter:
    """MSB-first bit packing onto a bytearray, flushing whole bytes as it goes."""

    __slots__ = ("_out", "_acc", "_n")

    def __init__(self, out: bytearray):
        self._out, self._acc, self._n = out, 0, 0

    def bits(self, value: int, width: int) -> None:
        self._acc = (self._acc << width) | value
        self._n += width
        while self._n >= 8:
            self._n -= 8
            self._out.append((self._acc >> self._n) & 0xFF)
        self._acc &= (1 << self._n) - 1

    def gamma(self, n: int) -> None:
        width = n.bit_length()
        self.bits(0, width - 1)
        self.bits(n, width)

    def finish(self) -> None:
        if self._n:
            self._out.append((self._acc << (8 - self._n)) & 0xFF)


def _encode_dense(out: bytearray, flat: np.ndarray) -> None:
    mode = _count_mode(flat)
    out.append(mode)
    if mode == _FLOAT_MODE:
        out += flat.astype(">f8").tobytes()
    else:
        for n in _scaled_ints(flat, mode):
            _put_varint(out, n)


def _encode_sparse(out: bytearray, idx: np.ndarray, values: np.ndarray) -> None:
    mode = _count_mode(values)
    out.append(mode)
    _put_varint(out, len(idx))
    counts = values.tolist() if mode == _FLOAT_MODE else _scaled_ints(values, mode)
    for i, c in zip(idx.tolist(), counts):
        out += bytes(divmod(i, N_ACTIONS))
        if mode == _FLOAT_MODE:
            out += _F64.pack(c)
        else:
            _put_varint(out, c)


def _encode_history(out: bytearray, h: np.ndarray) -> None:
    _put_varint(out, len(h))
    out += h[:, 0].astype(np.uint8).tobytes()
    acts = h[:, 1].astype(np.uint8)
    if len(acts) % 2:
        acts = np.append(acts, np.uint8(0))
    out += ((acts[0::2] << 4) | acts[1::2]).tobytes()


def _encode_sorted(out: bytearray, h: np.ndarray) -> None:
    order = np.argsort(h[:, 0], kind="stable")  # stable keeps time order per o
    obs, acts = h[order, 0].tolist(), h[order, 1].tolist()
    groups = _groups(obs)
    _put_varint(out, len(groups))
    w = _BitWriter(out)
    for o, start, stop in groups:
        w.bits(o, 8)
        w.gamma(stop - start)
        for a in acts[start:stop]:
            w.bits(a, 4)
    w.finish()


def _encode_rle(out: bytearray, idx: np.ndarray, values: np.ndarray) -> None:
    mode = _count_mode(values)
    out.append(mode)
    obs, acts = np.divmod(idx, N_ACTIONS)
    obs, acts = obs.tolist(), acts.tolist()
    counts = values.tolist() if mode == _FLOAT_MODE else _scaled_ints(values, mode)
    groups = _groups(obs)
    _put_varint(out, len(groups))
    w = _BitWriter(out)
    for o, start, stop in groups:
        w.bits(o, 8)
        w.gamma(stop - start)
        for a, c in zip(acts[start:stop], counts[start:stop]):
            w.bits(a, 4)
            if mode == _FLOAT_MODE:
                w.bits(_U64.unpack(_F64.pack(c))[0], 64)
            else:
                w.gamma(c)
    w.finish()


def _groups(obs: list[int]) -> list[tuple[int, int, int]]:
    """(o, start, stop) for each run of equal values in a sorted list."""
    groups = []
    start = 0
    for i in range(1, len(obs) + 1):
        if i == len(obs) or obs[i] != obs[start]:
            groups.append((obs[start], start, i))
            start = i
    return groups


# --------------------------------------------------------------------------
# Decoders (peer data: ProtocolError only)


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


class _Reader:
    """Byte-level cursor over a payload, then MSB-first bits from where it stopped."""

    __slots__ = ("_data", "_bit", "_where")

    def __init__(self, data: bytes, where: str):
        self._data, self._bit, self._where = data, 8, where  # past the tag byte

    def fail(self, problem: str) -> ProtocolError:
        return ProtocolError(f"{self._where}: {problem}")

    def remaining_bits(self) -> int:
        return len(self._data) * 8 - self._bit

    def byte(self) -> int:
        return self.bits(8)

    def take(self, n: int) -> bytes:
        start = self._bit >> 3  # only used byte-aligned
        if n > len(self._data) - start:
            raise self.fail("truncated")
        self._bit += 8 * n
        return self._data[start : start + n]

    def varint(self) -> int:
        n = shift = 0
        while True:
            b = self.byte()
            n |= (b & 0x7F) << shift
            if b < 0x80:
                return n
            shift += 7
            if shift >= 63:
                raise self.fail("varint longer than 9 bytes")

    def bits(self, width: int) -> int:
        end = self._bit + width
        if end > len(self._data) * 8:
            raise self.fail("truncated")
        first, last = self._bit >> 3, (end + 7) >> 3
        chunk = int.from_bytes(self._data[first:last], "big")
        self._bit = end
        return (chunk >> (8 * last - end)) & ((1 << width) - 1)

    def gamma(self) -> int:
        zeros = 0
        while not self.bits(1):
            zeros += 1
            if zeros > 63:
                raise self.fail("gamma code longer than 64 bits")
        return (1 << zeros) | self.bits(zeros)

    def f64(self) -> float:
        return _F64.unpack(_U64.pack(self.bits(64)))[0]

    def finish(self) -> None:
        pad = -self._bit % 8
        if self.remaining_bits() > pad:
            raise self.fail(f"{self.remaining_bits() // 8} trailing bytes")
        if self.bits(pad):
            raise self.fail("nonzero padding bits")


def _check_count(r: _Reader, c: float, zero_ok: bool) -> float:
    if not (0.0 <= c < COUNT_LIMIT) or (c == 0 and (not zero_ok or np.signbit(c))):
        raise r.fail(f"count {c!r} outside {'[0' if zero_ok else '(0'}, 2**53)")
    return c


def _read_count(r: _Reader, mode: int, zero_ok: bool, gamma: bool) -> float:
    if mode == _FLOAT_MODE:
        return _check_count(r, r.f64(), zero_ok)
    n = r.gamma() if gamma else r.varint()
    if n >= _INT_LIMIT:
        raise r.fail(f"count {n} / 2**{mode} has n >= 2**53")
    return _check_count(r, float(np.ldexp(float(n), -mode)), zero_ok)


def _read_mode(r: _Reader) -> int:
    mode = r.byte()
    if mode > _MAX_SHIFT and mode != _FLOAT_MODE:
        raise r.fail(f"unknown count mode 0x{mode:02x}")
    return mode


def _read_obs(r: _Reader, previous: int) -> int:
    o = r.bits(8)
    if o <= previous:
        raise r.fail(f"observation {o} after {previous} (not strictly ascending)")
    return o


def _read_action(r: _Reader, previous: int) -> int:
    a = r.bits(4)
    if a >= N_ACTIONS:
        raise r.fail(f"action {a} outside 0..8")
    if a <= previous:
        raise r.fail(f"action {a} after {previous} (not strictly ascending)")
    return a


def _table(idx, values) -> np.ndarray:
    flat = np.zeros(_CELLS)
    flat[np.asarray(idx, dtype=np.int64)] = values
    return flat.reshape(N_OBSERVATIONS, N_ACTIONS)


def _decode_dense(data: bytes) -> np.ndarray:
    r = _Reader(data, "dense")
    mode = _read_mode(r)
    if mode == _FLOAT_MODE:
        raw = r.take(8 * _CELLS)
        flat = np.frombuffer(raw, dtype=">f8").astype(np.float64)
        bad = ~((flat >= 0) & (flat < COUNT_LIMIT)) | np.signbit(flat)
        if bad.any():
            raise r.fail(f"count {float(flat[bad][0])!r} outside [0, 2**53)")
    else:
        flat = np.array([_read_count(r, mode, True, False) for _ in range(_CELLS)])
    r.finish()
    return flat.reshape(N_OBSERVATIONS, N_ACTIONS)


def _decode_sparse(data: bytes) -> np.ndarray:
    r = _Reader(data, "sparse")
    mode = _read_mode(r)
    n = r.varint()
    if n > _CELLS:
        raise r.fail(f"{n} entries, at most {_CELLS}")
    idx, values, previous = [], [], -1
    for _ in range(n):
        o, a = r.byte(), r.byte()
        if a >= N_ACTIONS:
            raise r.fail(f"action {a} outside 0..8")
        i = o * N_ACTIONS + a
        if i <= previous:
            raise r.fail(f"entry ({o}, {a}) not strictly after the previous one")
        previous = i
        idx.append(i)
        values.append(_read_count(r, mode, False, False))
    r.finish()
    return _table(idx, values)


def _decode_history(data: bytes) -> np.ndarray:
    r = _Reader(data, "history")
    t = r.varint()
    need = t + (t + 1) // 2
    if r.remaining_bits() // 8 != need:
        raise r.fail(f"{r.remaining_bits() // 8} bytes for T={t}, expected {need}")
    obs = np.frombuffer(r.take(t), dtype=np.uint8).astype(np.int64)
    packed = np.frombuffer(r.take((t + 1) // 2), dtype=np.uint8)
    acts = np.empty(2 * len(packed), dtype=np.int64)
    acts[0::2], acts[1::2] = packed >> 4, packed & 0x0F
    if t % 2 and acts[-1]:
        raise r.fail("nonzero padding nibble")
    acts = acts[:t]
    if (acts >= N_ACTIONS).any():
        raise r.fail(f"action {acts[acts >= N_ACTIONS][0]} outside 0..8")
    flat = np.bincount(obs * N_ACTIONS + acts, minlength=_CELLS)
    return flat.astype(np.float64).reshape(N_OBSERVATIONS, N_ACTIONS)


def _decode_sorted(data: bytes) -> np.ndarray:
    r = _Reader(data, "sorted")
    k = r.varint()
    if k > N_OBSERVATIONS:
        raise r.fail(f"{k} observations, at most {N_OBSERVATIONS}")
    flat = np.zeros(_CELLS)
    previous = -1
    for _ in range(k):
        o = previous = _read_obs(r, previous)
        length = r.gamma()
        if 4 * length > r.remaining_bits():
            raise r.fail("truncated")
        for _ in range(length):
            a = r.bits(4)
            if a >= N_ACTIONS:
                raise r.fail(f"action {a} outside 0..8")
            flat[o * N_ACTIONS + a] += 1
    r.finish()
    return flat.reshape(N_OBSERVATIONS, N_ACTIONS)


def _decode_rle_entries(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    r = _Reader(data, "rle")
    mode = _read_mode(r)
    k = r.varint()
    if k > N_OBSERVATIONS:
        raise r.fail(f"{k} observations, at most {N_OBSERVATIONS}")
    idx, values, previous = [], [], -1
    for _ in range(k):
        o = previous = _read_obs(r, previous)
        runs = r.gamma()
        if runs > N_ACTIONS:
            raise r.fail(f"{runs} runs for observation {o}, at most {N_ACTIONS}")
        a = -1
        for _ in range(runs):
            a = _read_action(r, a)
            idx.append(o * N_ACTIONS + a)
            values.append(_read_count(r, mode, False, True))
    r.finish()
    return np.array(idx, dtype=np.int64), np.array(values, dtype=np.float64)


def _decode_rle(data: bytes) -> np.ndarray:
    return _table(*_decode_rle_entries(data))


_DECODERS = {
    "dense": _decode_dense,
    "sparse": _decode_sparse,
    "history": _decode_history,
    "sorted": _decode_sorted,
    "rle": _decode_rle,
}
