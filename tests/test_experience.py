"""Experience codecs: exact round-trips, the thesis's worked examples, the RLE
merge, sizes, and fuzzing that only ProtocolError escapes a decoder."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import experience as E
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.mutation import mutate
from tests.mutations import MUTATIONS

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

TAGS = [0x11, 0x12, 0x13, 0x14, 0x15]


def bits(*groups: str) -> bytes:
    """Bytes from MSB-first bit groups, zero-padded to a whole byte."""
    s = "".join(groups)
    s += "0" * (-len(s) % 8)
    return bytes(int(s[i : i + 8], 2) for i in range(0, len(s), 8))


# --------------------------------------------------------------------------
# Strategies

observations = st.integers(0, 255)
actions = st.integers(0, 8)


@st.composite
def histories(draw, max_t=120):
    # A small pool of observations gives the repeats an episode has.
    pool = draw(st.lists(observations, min_size=1, max_size=30))
    t = draw(st.integers(0, max_t))
    rows = draw(st.lists(st.tuples(st.sampled_from(pool), actions), min_size=t, max_size=t))
    return np.array(rows, dtype=np.int64).reshape(-1, 2)


count_values = st.one_of(
    st.integers(1, 60).map(float),
    st.builds(lambda n, k: n / 2**k, st.integers(1, 2**20), st.integers(0, 63)),
    st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_infinity=False),
    st.floats(min_value=0.0, max_value=2.0**53, exclude_max=True, allow_subnormal=True),
    st.sampled_from([5e-324, 2.0**53 - 1, 1 / 3, 0.1, 2.0**-1074 * 3]),
)


@st.composite
def count_tables(draw):
    table = np.zeros((256, 9))
    cells = draw(st.lists(st.tuples(st.integers(0, 2303), count_values), max_size=60))
    for i, v in cells:
        table.flat[i] = v
    return table


def valid_payloads():
    return st.one_of(
        st.builds(lambda c, s: E.encode(c, s), count_tables(), st.sampled_from(["dense", "sparse", "rle"])),
        st.builds(lambda h, s: E.encode(h, s), histories(), st.sampled_from(list(E.SCHEMES))),
    )


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-exact equality of two float64 tables."""
    return a.dtype == b.dtype == np.float64 and a.shape == b.shape and a.tobytes() == b.tobytes()


# --------------------------------------------------------------------------
# Round trips


@FAST
@given(count_tables(), st.sampled_from(["dense", "sparse", "rle"]))
def test_count_schemes_round_trip_exactly(table, scheme):
    data = E.encode(table, scheme)
    assert E.scheme_of(data) == scheme
    assert same(E.decode(data), table)
    assert E.cost(scheme, table) == len(data)


@FAST
@given(histories(), st.sampled_from(list(E.SCHEMES)))
def test_every_scheme_decodes_a_history_to_its_counts(history, scheme):
    assert same(E.decode(E.encode(history, scheme)), E.counts_from_history(history))


@FAST
@given(histories(max_t=400))
def test_history_is_twelve_bits_per_decision(history):
    t = len(history)
    varint_len = max(1, -(-t.bit_length() // 7))
    assert len(E.encode(history, "history")) == 1 + varint_len + t + (t + 1) // 2


def test_counts_from_history():
    c = E.counts_from_history(np.array([[3, 1], [3, 1], [0, 8]]))
    assert c.shape == (256, 9) and c.dtype == np.float64
    assert c[3, 1] == 2 and c[0, 8] == 1 and c.sum() == 3


def test_empty_experience():
    empty = np.zeros((0, 2), dtype=np.int64)
    for scheme in E.SCHEMES:
        assert same(E.decode(E.encode(empty, scheme)), np.zeros((256, 9)))
    assert E.encode(np.zeros((256, 9)), "rle") == bytes([0x15, 0x00, 0x00])


def test_count_mode_choice():
    table = np.zeros((256, 9))
    table[7, 2] = 3
    assert E.encode(table, "sparse")[1] == 0  # plain integers
    table[7, 3] = 0.25
    assert E.encode(table, "sparse")[1] == 2  # n / 2**2
    table[7, 4] = 1 / 3
    assert E.encode(table, "sparse")[1] == 0xFF  # float64


# --------------------------------------------------------------------------
# The thesis's example (o1: a1 a2 a1 a4 a4, o2: a2, o3: a3 a3), worked by hand

SEED_HISTORY = np.array([(1, 1), (2, 2), (1, 2), (3, 3), (1, 1), (1, 4), (3, 3), (1, 4)])


def test_seed_example_sorted():
    # tag, K=3, then per observation o:8 gamma(L) and its actions in time order.
    expected = bytes([0x14, 0x03]) + bits(
        "00000001", "00101", "0001", "0010", "0001", "0100", "0100",  # o1: a1 a2 a1 a4 a4
        "00000010", "1", "0010",  # o2: a2
        "00000011", "010", "0011", "0011",  # o3: a3 a3
    )
    assert expected.hex() == "1403012890a201480d1980"
    assert E.encode(SEED_HISTORY, "sorted") == expected


def test_seed_example_rle():
    # tag, mode 0 (integers), K=3, then per observation o:8 gamma(runs) and
    # per run a:4 gamma(count): o1: 2a1 a2 2a4, o2: a2, o3: 2a3.
    expected = bytes([0x15, 0x00, 0x03]) + bits(
        "00000001", "011", "0001", "010", "0010", "1", "0100", "010",
        "00000010", "1", "0010", "1",
        "00000011", "1", "0011", "010",
    )
    assert expected.hex() == "150003" "01628a880a5039a0"
    assert E.encode(SEED_HISTORY, "rle") == expected
    assert E.encode(E.counts_from_history(SEED_HISTORY), "rle") == expected


def test_seed_example_history_and_sparse():
    assert E.encode(SEED_HISTORY, "history") == bytes(
        [0x13, 8, 1, 2, 1, 3, 1, 1, 3, 1, 0x12, 0x23, 0x14, 0x34]
    )
    assert E.encode(SEED_HISTORY, "sparse") == bytes(
        [0x12, 0x00, 5, 1, 1, 2, 1, 2, 1, 1, 4, 2, 2, 2, 1, 3, 3, 2]
    )


# --------------------------------------------------------------------------
# merge_halve


def test_merge_by_hand():
    a = E.encode(SEED_HISTORY, "rle")  # o1: 2a1 a2 2a4, o2: a2, o3: 2a3
    b = E.encode(np.array([(1, 2), (5, 5), (1, 3), (5, 5), (5, 5), (5, 5)]), "rle")  # o1: a2 a3, o5: 4a5
    merged = E.merge_halve(a, b)
    # Align by o, combine and re-sort actions, one count per action, halve:
    # o1: 1a1 1a2 0.5a3 1a4, o2: 0.5a2, o3: 1a3, o5: 2a5; mode 1 stores 2x.
    expected = bytes([0x15, 0x01, 0x04]) + bits(
        "00000001", "00100", "0001", "010", "0010", "010", "0011", "1", "0100", "010",
        "00000010", "1", "0010", "1",
        "00000011", "1", "0011", "010",
        "00000101", "1", "0101", "00100",
    )
    assert merged == expected
    table = E.decode(merged)
    assert table[1, 1:5].tolist() == [1.0, 1.0, 0.5, 1.0]
    assert table[2, 2] == 0.5 and table[3, 3] == 1.0 and table[5, 5] == 2.0
    assert table.sum() == (8 + 6) / 2


@FAST
@given(count_tables(), count_tables())
def test_merge_halve_is_the_exact_mean(a, b):
    merged = E.merge_halve(E.encode(a, "rle"), E.encode(b, "rle"))
    assert same(E.decode(merged), (a + b) / 2)


def test_merge_halve_repeatedly_stays_compact():
    rng = np.random.default_rng(3)
    pool = rng.integers(0, 256, 20)
    h = [np.stack([rng.choice(pool, 50), rng.integers(0, 9, 50)], 1) for _ in range(4)]
    ab = E.merge_halve(E.encode(h[0], "rle"), E.encode(h[1], "rle"))
    cd = E.merge_halve(E.encode(h[2], "rle"), E.encode(h[3], "rle"))
    abcd = E.merge_halve(ab, cd)
    assert abcd[1] <= 2  # still quarter-integers, not float64
    assert same(E.decode(abcd), sum(E.counts_from_history(x) for x in h) / 4)


def test_merge_halve_rejects_other_schemes():
    rle = E.encode(SEED_HISTORY, "rle")
    with pytest.raises(ProtocolError, match="expected rle"):
        E.merge_halve(rle, E.encode(SEED_HISTORY, "sparse"))
    with pytest.raises(ProtocolError):
        E.merge_halve(rle, rle[:-1])


# --------------------------------------------------------------------------
# Sizes


def sample_episode(seed: int, distinct: int, t: int = 50) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pool = rng.choice(256, distinct, replace=False)
    return np.stack([rng.choice(pool, t), rng.integers(0, 9, t)], 1)


@pytest.mark.parametrize("distinct", [15, 20, 30])
def test_typical_episode_is_a_few_tens_of_bytes(distinct):
    h = sample_episode(distinct, distinct)
    assert E.cost("history", h) == 2 + 50 + 25
    assert E.cost("rle", h) <= 80
    assert E.cost("sorted", h) <= E.cost("history", h)
    assert E.cost("rle", h) < E.cost("sparse", h) < E.cost("dense", h)


def test_repetitive_experience_favours_rle():
    rng = np.random.default_rng(0)
    # A converged policy: each observation always gets the same action.
    pool = rng.choice(256, 15, replace=False)
    o = rng.choice(pool, 50)
    h = np.stack([o, o % 9], 1)
    assert E.cost("rle", h) < E.cost("sorted", h) < E.cost("history", h)


# --------------------------------------------------------------------------
# Misuse (our own bad input): MisuseError


@pytest.mark.parametrize(
    "value, scheme",
    [
        (np.zeros((256, 9)), "zip"),
        (np.zeros((255, 9)), "rle"),
        (np.full((256, 9), -1.0), "sparse"),
        (np.full((256, 9), np.nan), "dense"),
        (np.full((256, 9), 2.0**53), "rle"),
        (np.zeros((256, 9), dtype=bool), "rle"),
        (np.zeros((256, 9)), "history"),  # counts have lost the time order
        (np.array([[256, 0]]), "history"),
        (np.array([[0, 9]]), "sorted"),
        (np.array([[0.0, 1.0]]), "history"),
        (np.array([[-1, 0]]), "rle"),
    ],
)
def test_bad_input_is_misuse(value, scheme):
    with pytest.raises(MisuseError):
        E.encode(value, scheme)


def test_oversized_history_is_misuse():
    with pytest.raises(MisuseError, match="MAX_PAYLOAD"):
        E.encode(np.zeros((MAX_PAYLOAD, 2), dtype=np.int64), "history")


def test_decode_needs_bytes():
    with pytest.raises(MisuseError):
        E.decode("15 00 00")


# --------------------------------------------------------------------------
# Bad payloads: ProtocolError, with a message naming the problem


@pytest.mark.parametrize(
    "data, problem",
    [
        (b"", "empty"),
        (b"\x16", "unknown scheme"),
        (b"\x25\x00\x00", "version 2"),
        (b"\x15\x00", "truncated"),
        (b"\x15\x40\x00", "count mode"),
        (b"\x15\x00\x00\x00", "trailing"),
        (bytes([0x15, 0x00, 0x01]) + bits("00000001", "1", "1001", "1"), "action 9 outside 0..8"),
        (bytes([0x15, 0x00, 0x01]) + bits("00000001", "1", "0001", "1", "1"), "padding"),
        (bytes([0x15, 0x00, 0x02]) + bits("00000101", "1", "0001", "1", "00000101", "1", "0001", "1"), "ascending"),
        (bytes([0x15, 0x00, 0x01]) + bits("00000001", "010", "0011", "1", "0010", "1"), "ascending"),
        (bytes([0x15, 0x00, 0x01]) + bits("00000001", "0001010"), "runs"),
        (bytes([0x15, 0x00, 0x01]) + bits("00000001", "1", "0001", "0" * 70), "gamma"),
        (bytes([0x15, 0xFF, 0x01]) + bits("00000001", "1", "0001", f"{0x7FF8000000000000:064b}"), "nan"),
        (bytes([0x12, 0x00, 0x01, 0x01, 0x09, 0x01]), "action 9"),
        (bytes([0x12, 0x00, 0x01, 0x01, 0x01, 0x00]), "count 0.0"),
        (bytes([0x12, 0x00, 0x02, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01]), "strictly"),
        (bytes([0x12, 0xFF, 0x01, 0x01, 0x01]) + np.array([-1.0], ">f8").tobytes(), "count -1.0"),
        (bytes([0x12, 0x00, 0x01, 0x01, 0x01]) + b"\xff" * 8 + b"\x7f", "n >= 2**53"),
        (bytes([0x12, 0x00]) + b"\xff" * 10, "varint"),
        (bytes([0x12, 0x00, 0xFF, 0x7F]), "entries"),
        (bytes([0x13, 0x03, 1, 2, 3, 0x11]), "bytes for T=3"),
        (bytes([0x13, 0x01, 1, 0x11]), "padding nibble"),
        (bytes([0x13, 0x02, 1, 2, 0x19]), "action 9"),
        (bytes([0x13]) + b"\xff" * 8 + b"\x7f", "bytes for T="),
        (bytes([0x14, 0x01]) + bits("00000001", "0" * 40 + "1" + "0" * 40), "truncated"),
        (bytes([0x14, 0x01]) + bits("00000001", "1", "1111"), "action 15"),
        (bytes([0x14, 0x82, 0x02]), "observations"),
        (bytes([0x11, 0x00]) + b"\x01" * 2303, "truncated"),
        (bytes([0x11, 0xFF]) + np.full(2304, np.inf, ">f8").tobytes(), "inf"),
        (bytes([0x11, 0xFF]) + np.full(2304, -0.0, ">f8").tobytes(), "-0.0"),
        (b"\x15" + b"\x00" * MAX_PAYLOAD, "MAX_PAYLOAD"),
    ],
)
def test_bad_payloads(data, problem):
    with pytest.raises(ProtocolError, match=problem.replace("*", r"\*").replace("(", r"\(")):
        E.decode(data)


def check_decode(data: bytes) -> None:
    """Decoding either fails with ProtocolError or gives a valid count table."""
    try:
        table = E.decode(data)
    except ProtocolError:
        return
    assert table.shape == (256, 9) and table.dtype == np.float64
    assert np.isfinite(table).all() and (table >= 0).all() and (table < 2.0**53).all()


@FUZZ
@given(st.sampled_from(TAGS + [0x00, 0x1F, 0x21]), st.binary(max_size=120))
def test_fuzz_random_bytes(tag, tail):
    check_decode(bytes([tag]) + tail)


@FUZZ
@given(valid_payloads(), MUTATIONS)
def test_fuzz_mutated_payloads(data, mutations):
    check_decode(mutate(data, mutations))


@FAST
@given(valid_payloads(), st.integers(1, 10**6))
def test_every_truncation_is_rejected(data, cut):
    cut = cut % len(data)
    with pytest.raises(ProtocolError):
        E.decode(data[:cut])


def test_deeply_halved_counts_travel_as_floats_when_shorter():
    # Gossip halves mass again and again: counts with full 52-bit fractions
    # need ~105-bit gamma codes in an integer mode, against 64 bits as float64.
    counts = np.zeros((256, 9))
    rng = np.random.default_rng(0)
    counts.flat[rng.choice(2304, 60, replace=False)] = 1.0 + rng.random(60)
    data = E.encode(counts, "rle")
    assert data[1] == 0xFF  # float64 mode
    assert np.array_equal(E.decode(data), counts)
    # Plain integer counts stay in integer mode, much smaller.
    own = np.zeros((256, 9))
    own[3, 1], own[3, 4], own[200, 8] = 2, 1, 5
    assert E.encode(own, "rle")[1] == 0
    assert len(E.encode(own, "rle")) < len(E.encode(counts, "rle"))
    # Few halvings of small integers: the integer mode is still shorter.
    assert E.encode(own / 8, "rle")[1] == 3
