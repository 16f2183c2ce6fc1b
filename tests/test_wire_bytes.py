"""The engine's count of the bytes an exchange puts on the wire (``coordinator.engine.wire_bytes``).

The payload lengths are the codecs' own (``counts_length`` against
``protocol.experience.encode``, the parameter codec's ``length`` against its
``encode``), a message's size is ``protocol.messages.encode``'s for any
field values, and the engine's per-episode totals equal, byte for byte, what
the links of the whole stack in memory carry: every exchange message once
per link (a broadcast once per module), for every condition that exchanges.
"""

import numpy as np
import pytest

from coordinator.engine import wire_bytes as wb
from coordinator.engine.local import run_local
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from module_node.exchange import END_ROUND, PARAMETER_ROUND
from protocol import experience, parameters
from protocol import messages as m
from protocol.errors import ProtocolError
from protocol.experience_kernels import RLE, SPARSE, counts_length
from scenarios.conditions import CONDITIONS
from scenarios.loader import load, replace

SEED = 11


def random_table(rng, kind: int) -> np.ndarray:
    """Counter tables of every kind the exchanges send: integers, halvings, averages, deep halvings."""
    t = np.zeros(2304)
    k = int(rng.integers(0, 300))
    cells = rng.choice(2304, k, replace=False)
    if kind == 0:
        t[cells] = rng.integers(1, 5, k)
    elif kind == 1:
        t[cells] = rng.integers(1, 50, k) / 2.0 ** int(rng.integers(0, 8))
    elif kind == 2:
        t[cells] = rng.random(k) * 3
    else:
        t[cells] = rng.integers(1, 1000, k) / 2.0 ** int(rng.integers(20, 60))
    return t.reshape(experience.TABLE_SHAPE)


def test_counts_length_is_the_encoders_length():
    rng = np.random.default_rng(3)
    for trial in range(800):
        table = random_table(rng, trial % 4)
        cells = np.flatnonzero(table)
        values = table.ravel()[cells]
        assert counts_length(cells, values, RLE)[0] == len(experience.encode(table, "rle")), trial
        assert counts_length(cells, values, SPARSE)[0] == len(experience.encode(table, "sparse")), trial


def test_parameter_payloads_round_trip_bit_for_bit_and_say_their_length():
    rng = np.random.default_rng(4)
    for rows in (0, 1, 17, 256):
        theta = np.zeros(experience.TABLE_SHAPE)
        chosen = rng.choice(256, rows, replace=False)
        theta[chosen] = rng.normal(size=(rows, 9))
        theta[chosen[:1], 3] = -0.0  # a signed zero survives
        data = parameters.encode(theta)
        assert len(data) == parameters.length(rows)
        assert (parameters.decode(data).view(np.int64) == theta.view(np.int64)).all()


@pytest.mark.parametrize("data, problem", [
    (b"", "empty"),
    (bytes([experience.encode(np.zeros((1, 2), dtype=np.int64), "rle")[0]]), "not a parameter payload"),
    (b"\x31\x01\x05", "bytes, 1 rows need"),
    (b"\x31\x02\x05\x04" + b"\x3f" * 144, "ascending"),
    (b"\x31\x01\x05" + b"\x00" * 72, "a row of zeros"),
    (b"\x31\x01\x05" + b"\x7f\xf0" + b"\x00" * 70, "not finite"),
    (b"\x31\xff\xff\xff", "bad row count"),
])
def test_bad_parameter_payloads_are_refused_by_name(data, problem):
    with pytest.raises(ProtocolError, match=problem):
        parameters.decode(data)


def test_message_sizes_are_the_encoders_for_any_field_values():
    base = wb.message_bases()
    counts = experience.encode(np.ones((300, 2), dtype=np.int64), "rle")
    big = experience.encode(np.arange(1, 2305, dtype=np.float64).reshape(256, 9) / 3, "rle")  # a bin16 field
    theta = parameters.encode(np.ones(experience.TABLE_SHAPE))
    for e, r, i in ((0, 0, 0), (127, 128, 5), (255, 256, 200), (70000, PARAMETER_ROUND + 3, 65535),
                    (2**33, END_ROUND, 1)):
        for payload in (counts, big):
            cases = [
                (m.RewardShare(episode=e, round=r, sender=i, value=0.25), wb.REWARD_SHARE, (r, i), None),
                (m.ExperienceShare(episode=e, round=r, sender=i, reward=1.0, experience=payload),
                 wb.EXPERIENCE_SHARE, (r, i), payload),
                (m.ExperienceShare(episode=e, round=r, sender=-1, reward=1.0, experience=payload),
                 wb.EXPERIENCE_SHARE, (r, -1), payload),
                (m.RoundDone(episode=e, round=r, module=i, converged=True, value=-3.0), wb.ROUND_DONE, (r, i), None),
                (m.RoundTick(episode=e, round=r), wb.ROUND_TICK, (r,), None),
                (m.Flood(episode=e, sender=i, origin=i // 2, reward=2.0, experience=payload), wb.FLOOD,
                 (i, i // 2), payload),
                (m.Gossip(episode=e, seq=r, sender=i, s_reward=0.5, weight=0.5, experience=payload), wb.GOSSIP,
                 (r, i), payload),
                (m.ParameterShare(episode=e, round=r, sender=i, parameters=theta), wb.PARAMETER_SHARE, (r, i), theta),
            ]
            for msg, kind, ints, data in cases:
                want = base[kind] + wb.int_extra(e) + sum(wb.int_extra(v) for v in ints)
                want += 0 if data is None else wb.bin_size(len(data))
                assert want == len(m.encode(msg)), msg.kind


class LinkCountingStack(MemoryStack):
    """The stack in memory, adding up the exchange messages on its links, once per link: episode -> bytes."""

    def __init__(self, *args, **kw):
        self.link_bytes: dict[int, int] = {}
        super().__init__(*args, **kw)

    def _put(self, src: int, dst: int, msg: m.Message) -> None:
        super()._put(src, dst, msg)
        if msg.kind in wb.EXCHANGE_KINDS:
            self.link_bytes[msg.episode] = self.link_bytes.get(msg.episode, 0) + len(m.encode(msg))


def small(update: str = "neighbors", **agreement):
    s = replace(load("locomotion-15"), "robot", modules=6, width=2)
    s = replace(s, "episode", steps=8, episodes=15)
    s = replace(s, "learning", alpha_start=0.5, alpha_end=0.2, alpha_decay=20)
    return replace(s, "agreement", update=update, **{"tolerance": 1e-3, "max_rounds": 60, "gossip_rounds": 12,
                                                      **agreement})


EXCHANGING = [c for c, rule in CONDITIONS.items() if rule.exchange != "none" or rule.averages_parameters]
CASES = [(c, "neighbors", {}) for c in EXCHANGING] + [
    ("agree-rc", "pairwise", {}), ("agree-end", "pairwise", {}), ("agree-step", "pairwise", {}),
    ("agree-rc", "neighbors", {"budget": 3}), ("agree-rc", "neighbors", {"tolerance": 0.1}),
    ("flood-id", "neighbors", {"max_rounds": 2}),
]


@pytest.mark.parametrize("condition, update, agreement", CASES)
def test_the_engines_bytes_are_what_the_stacks_links_carry(condition, update, agreement):
    s = small(update, **agreement)
    stack = LinkCountingStack(untimed_config(s, condition, seed=SEED, run=2), seed=5,
                             clock_first=condition == "flood-id")
    stack.run()
    want = run_local(s, condition, seed=SEED, run=2)
    got = np.array([stack.link_bytes.get(e, 0) for e in range(s.episode.episodes)])
    assert got.min() > 0  # every episode exchanged something
    np.testing.assert_array_equal(want.wire, got)


def test_conditions_that_exchange_nothing_count_no_bytes():
    s = small()
    for condition in ("dgaps", "dgaps-mean"):
        assert not run_local(s, condition, seed=SEED, run=2).wire.any()
