"""Compiled kernels of the experience codecs (the byte layouts are in protocol.experience).

Core objects: ``encode_counts`` (a flat 2304-cell count table -> a dense,
sparse or rle payload), ``encode_history`` (a T x 2 history -> a history or
sorted payload), ``decode`` (any payload -> the flat count table, or an
error code) and the error codes ``E_*``, which ``protocol.experience`` turns
into ``ProtocolError`` messages.

The kernels work on numpy uint8 buffers with an MSB-first bit cursor: Elias
gamma codes, 4- and 8-bit fields, LEB128 varints and big-endian float64
bits. Encoders write into buffers sized for the worst case of their input;
every read checks the payload's length first, so no input makes a kernel
index out of bounds; a decoder stops at the first problem and returns
``(code, a, b, c, f)``: the error code (``OK`` = 0), three integers and one
float that the message quotes. Gamma values in error details are returned
as (zeros, rest), the value being 2**zeros + rest, because a 64-bit gamma
code does not fit an int64.
"""

import math

import numpy as np

from protocol.jit import njit

N_OBSERVATIONS = 256
"""Observations o: 8 occupancy bits (docs/explanation/model.md, "The world")."""
N_ACTIONS = 9
"""Actions: NOP and the eight directions."""
TABLE_SHAPE = (N_OBSERVATIONS, N_ACTIONS)
"""The shape of every per-module table: theta, the counters, the policy."""
CELLS = N_OBSERVATIONS * N_ACTIONS
FLOAT_MODE = 0xFF
MAX_SHIFT = 63
INT_LIMIT = 1 << 53
COUNT_LIMIT = 2.0**53  # counts stay below it: beyond, float64 loses integers

# Scheme ids: the low nibble of the tag byte.
DENSE, SPARSE, HISTORY, SORTED, RLE = 1, 2, 3, 4, 5

# Encoder errors (our own bad input).
BAD_NONFINITE = 1
BAD_RANGE = 2

# Decoder errors; the comment says what a, b, c and f carry.
OK = 0
E_TRUNCATED = 1
E_VARINT = 2
E_GAMMA = 3
E_TRAILING = 4  # a: trailing bytes
E_PADDING = 5
E_MODE = 6  # a: mode byte
E_COUNT = 7  # f: the count
E_BIG_VARINT = 8  # a: n, c: mode
E_BIG_GAMMA = 9  # a, b: n as (zeros, rest), c: mode
E_ACTION = 10  # a: action
E_OBS_ORDER = 11  # a: observation, b: the previous one
E_ACTION_ORDER = 12  # a: action, b: the previous one
E_ENTRY_ORDER = 13  # a: observation, b: action
E_ENTRIES = 14  # a: declared entries
E_OBSERVATIONS = 15  # a: declared observations
E_RUNS = 16  # a, b: runs as (zeros, rest), c: observation
E_HISTORY_LENGTH = 17  # a: bytes there, b: T
E_NIBBLE = 18

_RLE_BOUND = 5 + (N_OBSERVATIONS * (8 + 7) + CELLS * (4 + 105)) // 8 + 1  # 105: gamma of n < 2**53
_SPARSE_BOUND = 4 + CELLS * (2 + 9)
_DENSE_BOUND = 2 + CELLS * 9


# --------------------------------------------------------------------------
# Writers: each returns the new byte position (and bit accumulator state).


@njit(inline=True)
def _put_varint(buf, p, n):
    while n >= 0x80:
        buf[p] = (n & 0x7F) | 0x80
        p += 1
        n >>= 7
    buf[p] = n
    return p + 1


@njit(inline=True)
def _put_bits(buf, p, acc, nacc, value, width):
    """Append ``width`` (0..32) bits of ``value``; (p, acc, nacc) is the writer's state."""
    acc = (acc << width) | value
    nacc += width
    while nacc >= 8:
        nacc -= 8
        buf[p] = (acc >> nacc) & 0xFF
        p += 1
    acc &= (1 << nacc) - 1
    return p, acc, nacc


@njit(inline=True)
def _put_gamma(buf, p, acc, nacc, n):
    """Elias gamma code of 1 <= n < 2**63."""
    width = 0
    while n >> width:
        width += 1
    zeros = width - 1
    while zeros > 32:
        p, acc, nacc = _put_bits(buf, p, acc, nacc, 0, 32)
        zeros -= 32
    p, acc, nacc = _put_bits(buf, p, acc, nacc, 0, zeros)
    if width > 32:
        p, acc, nacc = _put_bits(buf, p, acc, nacc, n >> 32, width - 32)
        width = 32
    return _put_bits(buf, p, acc, nacc, n & 0xFFFFFFFF, width)


@njit
def _flush(buf, p, acc, nacc):
    """Write the last partial byte, zero-padded; the end position."""
    if nacc:
        buf[p] = (acc << (8 - nacc)) & 0xFF
        p += 1
    return p


@njit
def _count_mode(values):
    """Smallest k with every value * 2**k an integer below 2**53, else FLOAT_MODE."""
    mode = 0
    scale = 1.0
    top = 0.0
    for v in values:
        top = max(top, v)
        while v * scale != math.floor(v * scale):  # scaling by a power of two is exact
            mode += 1
            scale *= 2.0
            if mode > MAX_SHIFT:
                return FLOAT_MODE
    if top * scale >= COUNT_LIMIT:
        return FLOAT_MODE
    return mode


@njit(inline=True)
def _bit_length(n):
    b = 0
    while n > 0:
        n >>= 1
        b += 1
    return b


@njit
def _cheaper_mode(values, mode, scheme):
    """mode, or FLOAT_MODE where 64-bit floats are shorter than the scaled integers.

    Repeated halving (gossip, merges) makes integer modes of 40+ bits whose
    gamma codes cost about twice a float64.
    """
    if mode == FLOAT_MODE:
        return mode
    scale = math.ldexp(1.0, mode)
    integer_bits = 0
    for v in values:
        b = _bit_length(np.int64(v * scale))
        if scheme == RLE:
            integer_bits += 2 * b - 1
        else:  # a varint: 7 bits a byte
            integer_bits += 8 * max(1, (b + 6) // 7)
    float_bits = 64 * values.shape[0]
    if scheme == DENSE:
        # zero cells: one varint byte against eight
        float_bits += 64 * (CELLS - values.shape[0])
        integer_bits += 8 * (CELLS - values.shape[0])
    return FLOAT_MODE if float_bits < integer_bits else mode


@njit(inline=True)
def _put_f64(buf, p, bits):
    for shift in range(56, -8, -8):
        buf[p] = (bits >> shift) & 0xFF
        p += 1
    return p


@njit
def encode_counts(flat, scheme):
    """(buffer, length, error) of a dense, sparse or rle payload of ``flat`` (2304 float64).

    error is BAD_NONFINITE or BAD_RANGE (a count outside [0, 2**53)) and then
    nothing is written; the payload is buffer[:length].
    """
    # One pass: check every cell, collect the nonzero ones (ascending (o, a)).
    idx = np.empty(CELLS, np.int64)
    values = np.empty(CELLS, np.float64)
    nonzero = 0
    nonfinite = out_of_range = False
    for i in range(CELLS):
        v = flat[i]
        if v == 0.0:  # -0.0 too
            continue
        if not math.isfinite(v):
            nonfinite = True
        elif v < 0.0 or v >= COUNT_LIMIT:
            out_of_range = True
        idx[nonzero] = i
        values[nonzero] = v
        nonzero += 1
    if nonfinite:
        return np.empty(0, np.uint8), 0, BAD_NONFINITE
    if out_of_range:
        return np.empty(0, np.uint8), 0, BAD_RANGE
    values = values[:nonzero]
    mode = _cheaper_mode(values, _count_mode(values), scheme)
    scale = math.ldexp(1.0, mode) if mode != FLOAT_MODE else 1.0
    bits = values.view(np.int64)  # counts are positive: the sign bit is clear
    if scheme == DENSE:
        buf = np.empty(_DENSE_BOUND, np.uint8)
        buf[0], buf[1] = 0x10 | DENSE, mode
        p = 2
        flat_bits = flat.view(np.int64)
        for i in range(CELLS):
            if mode == FLOAT_MODE:
                p = _put_f64(buf, p, flat_bits[i] if flat[i] != 0.0 else 0)  # -0.0 is written as 0.0
            else:
                p = _put_varint(buf, p, np.int64(flat[i] * scale))
        return buf, p, 0
    if scheme == SPARSE:
        buf = np.empty(_SPARSE_BOUND, np.uint8)
        buf[0], buf[1] = 0x10 | SPARSE, mode
        p = _put_varint(buf, 2, nonzero)
        for k in range(nonzero):
            buf[p], buf[p + 1] = idx[k] // N_ACTIONS, idx[k] % N_ACTIONS
            p += 2
            if mode == FLOAT_MODE:
                p = _put_f64(buf, p, bits[k])
            else:
                p = _put_varint(buf, p, np.int64(values[k] * scale))
        return buf, p, 0
    # rle: one group per observation; idx is sorted, so a group is a run of idx // 9
    buf = np.empty(_RLE_BOUND, np.uint8)
    buf[0], buf[1] = 0x10 | RLE, mode
    rows = 0
    previous = -1
    for k in range(nonzero):
        o = idx[k] // N_ACTIONS
        rows += o != previous
        previous = o
    p = _put_varint(buf, 2, rows)
    acc, nacc = 0, 0
    k = 0
    while k < nonzero:
        o = idx[k] // N_ACTIONS
        stop = _row_end(idx, k, nonzero)
        p, acc, nacc = _put_bits(buf, p, acc, nacc, o, 8)
        p, acc, nacc = _put_gamma(buf, p, acc, nacc, stop - k)
        for j in range(k, stop):
            p, acc, nacc = _put_bits(buf, p, acc, nacc, idx[j] % N_ACTIONS, 4)
            if mode == FLOAT_MODE:
                p, acc, nacc = _put_bits(buf, p, acc, nacc, bits[j] >> 32, 32)
                p, acc, nacc = _put_bits(buf, p, acc, nacc, bits[j] & 0xFFFFFFFF, 32)
            else:
                p, acc, nacc = _put_gamma(buf, p, acc, nacc, np.int64(values[j] * scale))
        k = stop
    return buf, _flush(buf, p, acc, nacc), 0


@njit(inline=True)
def _row_end(cells, k, n):
    """The end of the run of cells[k:n] (ascending flat cells) in cells[k]'s observation row."""
    o = cells[k] // N_ACTIONS
    stop = k + 1
    while stop < n and cells[stop] // N_ACTIONS == o:
        stop += 1
    return stop


@njit
def varint_length(n):
    """Bytes of the LEB128 varint of n >= 0."""
    size = 1
    while n >= 0x80:
        n >>= 7
        size += 1
    return size


@njit
def counts_length(cells, values, scheme):
    """(length, mode) of the sparse or rle payload ``encode_counts`` makes of a table, without writing it.

    ``cells`` are the table's nonzero cells (flat o * 9 + a, ascending) and
    ``values`` their counts, finite and in range (a table ``encode_counts``
    accepts): the same mode choice, the same layout, counted.
    """
    mode = _cheaper_mode(values, _count_mode(values), scheme)
    scale = math.ldexp(1.0, mode) if mode != FLOAT_MODE else 1.0
    n = values.shape[0]
    if scheme == SPARSE:
        size = 2 + varint_length(n)
        for k in range(n):
            size += 2 + (8 if mode == FLOAT_MODE else varint_length(np.int64(values[k] * scale)))
        return size, mode
    rows = 0
    bits = 0
    k = 0
    while k < n:
        stop = _row_end(cells, k, n)
        rows += 1
        bits += 8 + 2 * _bit_length(stop - k) - 1
        for j in range(k, stop):
            bits += 4 + (64 if mode == FLOAT_MODE else 2 * _bit_length(np.int64(values[j] * scale)) - 1)
        k = stop
    return 2 + varint_length(rows) + (bits + 7) // 8, mode


@njit
def history_length(steps):
    """Bytes of a history payload of ``steps`` decisions (``encode_history``'s layout)."""
    return 1 + steps + (steps + 1) // 2 + int(varint_length(steps))


@njit
def encode_history(h, scheme):
    """(buffer, length) of a history or sorted payload of ``h`` (T x 2 int64, checked)."""
    t = h.shape[0]
    if scheme == HISTORY:
        buf = np.empty(11 + t + (t + 1) // 2, np.uint8)
        buf[0] = 0x10 | HISTORY
        p = _put_varint(buf, 1, t)
        for s in range(t):
            buf[p + s] = h[s, 0]
        p += t
        for s in range(0, t, 2):
            low = h[s + 1, 1] if s + 1 < t else 0
            buf[p] = (h[s, 1] << 4) | low
            p += 1
        return buf, p
    # sorted: a stable bucket sort by observation keeps time order within one
    length = np.zeros(N_OBSERVATIONS, np.int64)
    for s in range(t):
        length[h[s, 0]] += 1
    start = np.zeros(N_OBSERVATIONS + 1, np.int64)
    for o in range(N_OBSERVATIONS):
        start[o + 1] = start[o] + length[o]
    fill = start[:-1].copy()
    acts = np.empty(t, np.int64)
    for s in range(t):
        o = h[s, 0]
        acts[fill[o]] = h[s, 1]
        fill[o] += 1
    rows = 0
    for o in range(N_OBSERVATIONS):
        if length[o]:
            rows += 1
    # per observation at most 8 + 127 bits (gamma of a 64-bit length), then 4 bits per decision
    buf = np.empty(12 + N_OBSERVATIONS * 17 + (t + 1) // 2, np.uint8)
    buf[0] = 0x10 | SORTED
    p = _put_varint(buf, 1, rows)
    acc, nacc = 0, 0
    for o in range(N_OBSERVATIONS):
        if length[o] == 0:
            continue
        p, acc, nacc = _put_bits(buf, p, acc, nacc, o, 8)
        p, acc, nacc = _put_gamma(buf, p, acc, nacc, length[o])
        for k in range(start[o], start[o + 1]):
            p, acc, nacc = _put_bits(buf, p, acc, nacc, acts[k], 4)
    return buf, _flush(buf, p, acc, nacc)


# --------------------------------------------------------------------------
# Readers: bit positions; a negative value means the read failed.


@njit(inline=True)
def _bits(data, bp, width):
    """``width`` (0..32) bits at bit position bp, MSB first; -1 past the end."""
    end = bp + width
    if end > data.size * 8:
        return -1
    if width == 0:
        return 0
    last = (end + 7) >> 3
    acc = 0
    for i in range(bp >> 3, last):
        acc = (acc << 8) | np.int64(data[i])
    return (acc >> (8 * last - end)) & ((1 << width) - 1)


@njit(inline=True)
def _varint(data, bp):
    """(n, bp) of a byte-aligned LEB128 varint; n is -1 if truncated, -2 if over 9 bytes."""
    n = 0
    shift = 0
    p = bp >> 3
    while True:
        if p >= data.size:
            return -1, bp
        b = np.int64(data[p])
        p += 1
        n |= (b & 0x7F) << shift
        if b < 0x80:
            return n, 8 * p
        shift += 7
        if shift >= 63:
            return -2, bp


@njit(inline=True)
def _gamma(data, bp):
    """(zeros, rest, bp) of an Elias gamma code worth 2**zeros + rest.

    zeros is -1 if truncated, -2 if more than 63 leading zeros.
    """
    nbits = data.size * 8
    zeros = 0
    while True:
        if bp >= nbits:
            return -1, 0, bp
        bit = (np.int64(data[bp >> 3]) >> (7 - (bp & 7))) & 1
        bp += 1
        if bit:
            break
        zeros += 1
        if zeros > 63:
            return -2, 0, bp
    if zeros > 32:
        hi = _bits(data, bp, zeros - 32)
        lo = _bits(data, bp + zeros - 32, 32)
        if lo < 0:
            return -1, 0, bp
        return zeros, (hi << 32) | lo, bp + zeros
    rest = _bits(data, bp, zeros)
    if rest < 0:
        return -1, 0, bp
    return zeros, rest, bp + zeros


@njit(inline=True)
def _f64_bits(data, p):
    """The int64 holding the big-endian float64 at byte p (caller checked the length)."""
    b = 0
    for i in range(p, p + 8):
        b = (b << 8) | np.int64(data[i])
    return b


@njit(inline=True)
def _bad_count(c, zero_ok):
    if not (0.0 <= c < COUNT_LIMIT):
        return True
    return c == 0.0 and (not zero_ok or math.copysign(1.0, c) < 0.0)


@njit
def _finish(data, bp):
    """Trailing bytes and nonzero padding after the last field."""
    pad = (8 - (bp & 7)) & 7
    remaining = data.size * 8 - bp
    if remaining > pad:
        return E_TRAILING, remaining // 8, 0, 0, 0.0
    if _bits(data, bp, pad) != 0:
        return E_PADDING, 0, 0, 0, 0.0
    return OK, 0, 0, 0, 0.0


@njit
def _stream_error(code):
    """The error of a failed varint or gamma read."""
    return (E_TRUNCATED if code == -1 else E_VARINT), 0, 0, 0, 0.0


@njit
def _read_mode(data):
    """(error code, mode) of the count-mode byte after the tag."""
    if data.size < 2:
        return E_TRUNCATED, 0
    mode = np.int64(data[1])
    if mode > MAX_SHIFT and mode != FLOAT_MODE:
        return E_MODE, mode
    return OK, mode


@njit
def _decode_dense(data, out, out_bits):
    err, mode = _read_mode(data)
    if err:
        return err, mode, 0, 0, 0.0
    bp = 16
    if mode == FLOAT_MODE:
        if data.size - 2 < 8 * CELLS:
            return E_TRUNCATED, 0, 0, 0, 0.0
        for i in range(CELLS):
            out_bits[i] = _f64_bits(data, 2 + 8 * i)
        for i in range(CELLS):
            if _bad_count(out[i], True):
                return E_COUNT, 0, 0, 0, out[i]
        bp += 64 * CELLS
    else:
        for i in range(CELLS):
            n, bp = _varint(data, bp)
            if n < 0:
                return _stream_error(n)
            if n >= INT_LIMIT:
                return E_BIG_VARINT, n, 0, mode, 0.0
            out[i] = math.ldexp(float(n), -mode)
    return _finish(data, bp)


@njit
def _decode_sparse(data, out, out_bits):
    err, mode = _read_mode(data)
    if err:
        return err, mode, 0, 0, 0.0
    entries, bp = _varint(data, 16)
    if entries < 0:
        return _stream_error(entries)
    if entries > CELLS:
        return E_ENTRIES, entries, 0, 0, 0.0
    nbits = data.size * 8
    previous = -1
    for _ in range(entries):
        if bp + 16 > nbits:
            return E_TRUNCATED, 0, 0, 0, 0.0
        o = np.int64(data[bp >> 3])
        a = np.int64(data[(bp >> 3) + 1])
        bp += 16
        if a >= N_ACTIONS:
            return E_ACTION, a, 0, 0, 0.0
        i = o * N_ACTIONS + a
        if i <= previous:
            return E_ENTRY_ORDER, o, a, 0, 0.0
        previous = i
        if mode == FLOAT_MODE:
            if bp + 64 > nbits:
                return E_TRUNCATED, 0, 0, 0, 0.0
            out_bits[i] = _f64_bits(data, bp >> 3)
            bp += 64
            if _bad_count(out[i], False):
                return E_COUNT, 0, 0, 0, out[i]
        else:
            n, bp = _varint(data, bp)
            if n < 0:
                return _stream_error(n)
            if n >= INT_LIMIT:
                return E_BIG_VARINT, n, 0, mode, 0.0
            if n == 0:
                return E_COUNT, 0, 0, 0, 0.0
            out[i] = math.ldexp(float(n), -mode)
    return _finish(data, bp)


@njit
def _decode_history(data, out):
    t, bp = _varint(data, 8)
    if t < 0:
        return _stream_error(t)
    p = bp >> 3
    there = data.size - p
    # t > there first: t + ceil(t / 2) could overflow
    if t > there or there != t + (t + 1) // 2:
        return E_HISTORY_LENGTH, there, t, 0, 0.0
    acts = p + t
    if t % 2 and np.int64(data[data.size - 1]) & 0x0F:
        return E_NIBBLE, 0, 0, 0, 0.0
    for s in range(t):
        packed = np.int64(data[acts + s // 2])
        a = packed & 0x0F if s % 2 else packed >> 4
        if a >= N_ACTIONS:
            return E_ACTION, a, 0, 0, 0.0
    for s in range(t):
        packed = np.int64(data[acts + s // 2])
        a = packed & 0x0F if s % 2 else packed >> 4
        out[np.int64(data[p + s]) * N_ACTIONS + a] += 1.0
    return OK, 0, 0, 0, 0.0


@njit
def _decode_sorted(data, out):
    rows, bp = _varint(data, 8)
    if rows < 0:
        return _stream_error(rows)
    if rows > N_OBSERVATIONS:
        return E_OBSERVATIONS, rows, 0, 0, 0.0
    nbits = data.size * 8
    previous = -1
    for _ in range(rows):
        o = _bits(data, bp, 8)
        if o < 0:
            return E_TRUNCATED, 0, 0, 0, 0.0
        bp += 8
        if o <= previous:
            return E_OBS_ORDER, o, previous, 0, 0.0
        previous = o
        zeros, rest, bp = _gamma(data, bp)
        if zeros < 0:
            return (E_TRUNCATED if zeros == -1 else E_GAMMA), 0, 0, 0, 0.0
        if zeros >= 32:  # 4 * 2**32 bits is more than any payload holds
            return E_TRUNCATED, 0, 0, 0, 0.0
        length = (1 << zeros) | rest
        if 4 * length > nbits - bp:
            return E_TRUNCATED, 0, 0, 0, 0.0
        for _ in range(length):
            a = _bits(data, bp, 4)
            bp += 4
            if a >= N_ACTIONS:
                return E_ACTION, a, 0, 0, 0.0
            out[o * N_ACTIONS + a] += 1.0
    return _finish(data, bp)


@njit
def _decode_rle(data, out, out_bits):
    err, mode = _read_mode(data)
    if err:
        return err, mode, 0, 0, 0.0
    rows, bp = _varint(data, 16)
    if rows < 0:
        return _stream_error(rows)
    if rows > N_OBSERVATIONS:
        return E_OBSERVATIONS, rows, 0, 0, 0.0
    previous = -1
    for _ in range(rows):
        o = _bits(data, bp, 8)
        if o < 0:
            return E_TRUNCATED, 0, 0, 0, 0.0
        bp += 8
        if o <= previous:
            return E_OBS_ORDER, o, previous, 0, 0.0
        previous = o
        zeros, rest, bp = _gamma(data, bp)
        if zeros < 0:
            return (E_TRUNCATED if zeros == -1 else E_GAMMA), 0, 0, 0, 0.0
        if zeros >= 4 or (1 << zeros) + rest > N_ACTIONS:
            return E_RUNS, zeros, rest, o, 0.0
        a_previous = -1
        for _ in range((1 << zeros) + rest):
            a = _bits(data, bp, 4)
            if a < 0:
                return E_TRUNCATED, 0, 0, 0, 0.0
            bp += 4
            if a >= N_ACTIONS:
                return E_ACTION, a, 0, 0, 0.0
            if a <= a_previous:
                return E_ACTION_ORDER, a, a_previous, 0, 0.0
            a_previous = a
            i = o * N_ACTIONS + a
            if mode == FLOAT_MODE:
                hi = _bits(data, bp, 32)
                lo = _bits(data, bp + 32, 32)
                if lo < 0:
                    return E_TRUNCATED, 0, 0, 0, 0.0
                bp += 64
                out_bits[i] = (hi << 32) | lo
                if _bad_count(out[i], False):
                    return E_COUNT, 0, 0, 0, out[i]
            else:
                n_zeros, n_rest, bp = _gamma(data, bp)
                if n_zeros < 0:
                    return (E_TRUNCATED if n_zeros == -1 else E_GAMMA), 0, 0, 0, 0.0
                if n_zeros >= 53:
                    return E_BIG_GAMMA, n_zeros, n_rest, mode, 0.0
                out[i] = math.ldexp(float((1 << n_zeros) | n_rest), -mode)
    return _finish(data, bp)


@njit
def decode(data, out):
    """Decode the payload ``data`` (uint8, known tag) into ``out`` (2304 zeros).

    Returns (code, a, b, c, f): code OK, or the first problem found (the
    module docstring lists what a, b, c and f carry).
    """
    out_bits = out.view(np.int64)  # float64 counts are written as their bits
    scheme = np.int64(data[0]) & 0x0F
    if scheme == DENSE:
        return _decode_dense(data, out, out_bits)
    if scheme == SPARSE:
        return _decode_sparse(data, out, out_bits)
    if scheme == HISTORY:
        return _decode_history(data, out)
    if scheme == SORTED:
        return _decode_sorted(data, out)
    return _decode_rle(data, out, out_bits)
