"""An exact codec for one module's parameters theta (256 x 9 float64), for parameter averaging.

Core objects: ``encode`` / ``decode`` (a table <-> payload bytes), ``length``
(the payload's size for a number of rows, without encoding), ``Parameters``
(a received payload and the table it holds: what the message decoder makes
of a ``ParameterShare``'s field) and ``TAG``.

Layout ("rows": only the rows that hold anything): one tag byte ``TAG``,
varint K (unsigned LEB128), K bytes naming the rows (observations, strictly
ascending), then the K x 9 values of those rows, big-endian float64, row by
row. A row is sent when any of its nine values has a nonzero bit pattern,
so the table round-trips bit for bit (a row of +0.0 is the absent row; -0.0
is sent). Rows nobody has visited stay exactly zero under GAPS updates and
averaging, so early in learning a table is a few rows; all 256 rows are
18 691 bytes.

``decode`` accepts only well-formed payloads and raises ``ProtocolError``
for anything else: another tag, truncation, trailing bytes, rows out of
order, a row of nothing but +0.0, a value that is not finite.
"""

import numpy as np

from protocol.jit import njit
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.experience import WireBytes
from protocol.experience_kernels import N_ACTIONS, N_OBSERVATIONS, TABLE_SHAPE, varint_length

TAG = 0x31
"""The first byte of a parameter payload (version 3 << 4 | 1: apart from the experience schemes' tags)."""
ROW_BYTES = 8 * N_ACTIONS
"""The bytes of one row's values."""
_BIG = np.dtype(">f8")


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


@njit(leaf=True)
def length(rows):
    """Bytes of a payload of ``rows`` rows (compiled: the engine counts with it)."""
    return 1 + varint_length(rows) + rows * (1 + ROW_BYTES)


def encode(theta) -> bytes:
    """The payload of a 256 x 9 float64 table; MisuseError for another shape or a value that is not finite."""
    table = np.asarray(theta)
    if table.shape != TABLE_SHAPE or table.dtype.kind != "f":
        raise MisuseError(f"parameters must be a {TABLE_SHAPE} float table, got {table.shape} {table.dtype}")
    table = np.ascontiguousarray(table, dtype=np.float64)
    if not np.isfinite(table).all():
        raise MisuseError("parameters must be finite")
    rows = np.flatnonzero((table.view(np.int64) != 0).any(axis=1))
    return b"".join((bytes((TAG,)), _varint(len(rows)), rows.astype(np.uint8).tobytes(),
                     table[rows].astype(_BIG).tobytes()))


def decode(data) -> np.ndarray:
    """The 256 x 9 float64 table of a payload; ProtocolError if it is not a well-formed one."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MisuseError(f"parameter payload must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_PAYLOAD:
        raise ProtocolError(f"parameter payload of {len(data)} bytes exceeds MAX_PAYLOAD")
    if not data or data[0] != TAG:
        raise ProtocolError("parameters: not a parameter payload" + (f" (tag 0x{data[0]:02x})" if data else " (empty)"))
    rows, p, shift = 0, 1, 0
    while True:
        if p >= len(data) or shift > 14:
            raise ProtocolError("parameters: bad row count")
        b = data[p]
        rows |= (b & 0x7F) << shift
        p += 1
        shift += 7
        if not b & 0x80:
            break
    if rows > N_OBSERVATIONS:
        raise ProtocolError(f"parameters: {rows} rows, at most {N_OBSERVATIONS}")
    if len(data) != p + rows * (1 + ROW_BYTES):
        raise ProtocolError(f"parameters: {len(data)} bytes, {rows} rows need {p + rows * (1 + ROW_BYTES)}")
    index = np.frombuffer(data, np.uint8, rows, p).astype(np.int64)
    if rows > 1 and not (np.diff(index) > 0).all():
        raise ProtocolError("parameters: rows not strictly ascending")
    values = np.frombuffer(data, _BIG, rows * N_ACTIONS, p + rows).astype(np.float64).reshape(rows, N_ACTIONS)
    if not np.isfinite(values).all():
        raise ProtocolError("parameters: a value is not finite")
    if rows and not (values.view(np.int64) != 0).any(axis=1).all():
        raise ProtocolError("parameters: a row of zeros is sent")
    table = np.zeros(TABLE_SHAPE)
    table[index] = values
    return table


class Parameters(WireBytes):
    """A received parameter payload, decoded once (``read``: ProtocolError if invalid), and its read-only table.

    Equal to another ``Parameters``, or to bytes, with the same bytes."""

    __slots__ = ()

    @property
    def theta(self) -> np.ndarray:
        """The 256 x 9 float64 table."""
        return self.table

    @classmethod
    def read(cls, data) -> "Parameters":
        """A received payload, decoded and checked (ProtocolError naming the problem)."""
        return cls(bytes(data), decode(data))

    def __repr__(self):
        return f"Parameters({len(self.data)} bytes)"
