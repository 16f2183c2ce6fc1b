"""Byte-level mutations of valid encodings, for fuzzing decoders.

Core objects: ``MUTATIONS`` (a hypothesis strategy of up to four edits) and
``mutate`` (apply them to a byte string).
"""

from hypothesis import strategies as st

MUTATIONS = st.lists(
    st.tuples(st.sampled_from(["flip", "insert", "delete", "set"]), st.integers(0, 10**6), st.integers(0, 255)),
    min_size=1,
    max_size=4,
)


def mutate(data: bytes, mutations) -> bytes:
    buf = bytearray(data)
    for op, pos, value in mutations:
        if op == "insert":
            buf.insert(pos % (len(buf) + 1), value)
        elif buf and op == "flip":
            buf[pos % len(buf)] ^= 1 << (value % 8)
        elif buf and op == "delete":
            del buf[pos % len(buf)]
        elif buf and op == "set":
            buf[pos % len(buf)] = value
    return bytes(buf)
