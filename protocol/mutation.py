"""Byte-level mutations of valid encodings: the hostile input of the fuzz tests and ``dgaps fuzz``.

Core objects: ``EDITS`` (the edit kinds), ``mutate`` (apply a list of edits
to a byte string) and ``random_edits`` (one to ``max_edits`` edits drawn from
a ``numpy.random.Generator``). An edit is ``(kind, position, value)``:
``flip`` bit ``value % 8`` of the byte at ``position``, ``insert`` byte
``value`` before it, ``delete`` it, or ``set`` it to ``value``; positions
wrap around the current length, so any edit applies to any string (an edit
other than ``insert`` on an empty string does nothing). The tests draw the
same edits from a hypothesis strategy (``tests/mutations.py``).
"""

import numpy as np

EDITS = ("flip", "insert", "delete", "set")
MAX_POSITION = 10**6
"""Positions are drawn below this (they wrap around the length)."""


def mutate(data: bytes, edits) -> bytes:
    """data with every (kind, position, value) edit applied in turn."""
    buf = bytearray(data)
    for kind, pos, value in edits:
        if kind == "insert":
            buf.insert(pos % (len(buf) + 1), value)
        elif buf and kind == "flip":
            buf[pos % len(buf)] ^= 1 << (value % 8)
        elif buf and kind == "delete":
            del buf[pos % len(buf)]
        elif buf and kind == "set":
            buf[pos % len(buf)] = value
    return bytes(buf)


def random_edits(rng: np.random.Generator, max_edits: int = 4) -> list[tuple[str, int, int]]:
    """1 to max_edits edits, uniformly drawn (one draw from rng)."""
    k, *rest = rng.integers(0, MAX_POSITION, 1 + 3 * max_edits).tolist()
    return [(EDITS[rest[3 * j] % len(EDITS)], rest[3 * j + 1], rest[3 * j + 2] % 256) for j in range(1 + k % max_edits)]
