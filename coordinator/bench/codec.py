"""``dgaps bench codec``: what the experience codecs and the exchange messages cost per call, in one table.

Core objects: ``bench_codec`` (the table and its figures), ``samples`` (the
payloads timed) and ``exchange_in_memory``.

Two experiences: a typical own episode (T = 50, 16 distinct observations,
uniform actions: integer counts, mode 0) and an averaged table as agree-rc's
modules send it after a few neighbour-averaging rounds (about 40 rows,
counts divided by 3 twice: float64 mode). It says microseconds per encode,
decode and merge, and per ``protocol.messages`` encode and decode of an
``ExperienceShare`` carrying the averaged table, and per receive (decode and
the counts a core uses: ``messages.experience_of``, where it exists, else a
second ``experience.decode``); message calls each get a payload not seen
before, as a receiving module does. Then the messages' wire form (msgpack
arrays) beside maps of field names, bytes and decode time of three kinds:
what chose arrays. Last, one agree-rc exchange of 15
modules over ``coordinator.simulation.memory_bus`` (wire form: every message
encoded and decoded): the CPU that the protocol and the cores spend per
round, the part of a zenoh round that is ours. Numbers, not assertions: the
machine is shared, so compare rows of one run. numpy and the codecs are
imported when the benchmark runs.
"""

import time
import timeit
from collections.abc import Callable

BATCHES = 7
"""Timed batches per figure; the median is reported."""
MESSAGES = 256
"""Distinct ExperienceShare payloads the message timings cycle through."""


def samples():
    """(own T x 2 history, averaged 256 x 9 float64 table), from a fixed seed."""
    import numpy as np

    from protocol import experience as E

    rng = np.random.default_rng(2024)
    pool = rng.choice(E.N_OBSERVATIONS, 60, replace=False)

    def episode(distinct: int):
        obs = rng.choice(pool[rng.permutation(60)[:distinct]], 50)
        return np.stack([obs, rng.integers(0, E.N_ACTIONS, 50)], 1)

    own = episode(16)
    tables = [E.counts_from_history(episode(16)) for _ in range(5)]
    first = (tables[0] + tables[1] + tables[2]) / 3  # one round at degree 2
    return own, (first + tables[3] + tables[4]) / 3  # and a second


def exchange_in_memory() -> tuple[int, float]:
    """(rounds, seconds) of one agree-rc exchange of 15 own episodes on a 3 x 5 block (locomotion-15's agreement)."""
    import numpy as np

    from coordinator.core.exchange_clock import clock_for
    from coordinator.physics.lattice import Lattice
    from coordinator.simulation.memory_bus import Bus, exchange
    from module_node.cores import make_core
    from protocol import experience as E
    from scenarios.conditions import ConditionName as C
    from scenarios.loader import load

    agreement = load("locomotion-15").agreement
    lattice = Lattice([(x, y) for y in range(5) for x in range(3)])
    rng = np.random.default_rng(7)
    counts = [E.counts_from_history(np.stack([rng.choice(rng.choice(E.N_OBSERVATIONS, 16), 50),
                                              rng.integers(0, E.N_ACTIONS, 50)], 1))
              for _ in range(15)]
    rewards = rng.random(15)
    best = None
    for seed in range(3):  # the first warms up; the best of the others
        cores = {i: make_core(C.AGREE_RC, i, agreement) for i in range(15)}
        clock = clock_for(C.AGREE_RC, agreement)
        t0 = time.perf_counter()
        exchange(Bus(seed), cores, clock, 0, lattice, rewards, counts)
        elapsed = time.perf_counter() - t0
        if seed and (best is None or elapsed < best):
            best = elapsed
    return clock.rounds, best


def _us(fn, repeat: int) -> float:
    """Median microseconds per call of fn over BATCHES batches of ``repeat`` calls."""
    fn()
    times = timeit.repeat(fn, number=repeat, repeat=BATCHES)
    return sorted(times)[BATCHES // 2] / repeat * 1e6


def _cycled_us(fn, items: list) -> float:
    """Median microseconds per call of fn on the next item, over BATCHES passes through the items."""
    def one_pass():
        for x in items:
            fn(x)

    one_pass()
    return sorted(timeit.repeat(one_pass, number=1, repeat=BATCHES))[BATCHES // 2] / len(items) * 1e6


def _codecs(own, own_counts, averaged, repeat: int, say: Callable[[str], None]) -> list[dict]:
    from protocol import experience as E

    cases = [
        ("own history, rle", own, "rle"),
        ("own history, sorted", own, "sorted"),
        ("own history, history", own, "history"),
        ("own counts, rle", own_counts, "rle"),
        ("own counts, sparse", own_counts, "sparse"),
        ("averaged float64, rle", averaged, "rle"),
        ("averaged float64, sparse", averaged, "sparse"),
        ("averaged float64, dense", averaged, "dense"),
    ]
    rows = []
    for name, value, scheme in cases:
        data = E.encode(value, scheme)
        row = {"what": name, "bytes": len(data), "encode_us": _us(lambda: E.encode(value, scheme), repeat),
               "decode_us": _us(lambda: E.decode(data), repeat)}
        rows.append(row)
        say(f"{name:<34} {row['bytes']:6d} {row['encode_us']:10.1f} {row['decode_us']:10.1f}")
    a, b = E.encode(own, "rle"), E.encode(own_counts / 2, "rle")
    row = {"what": "merge_halve of two own rle", "bytes": len(E.merge_halve(a, b)),
           "encode_us": _us(lambda: E.merge_halve(a, b), repeat), "decode_us": None}
    rows.append(row)
    say(f"{row['what']:<34} {row['bytes']:6d} {row['encode_us']:10.1f} {'':>10}")
    return rows


def _messages(averaged, say: Callable[[str], None]) -> dict:
    """ExperienceShare encode, decode and receive: every call sees a payload it has not seen before, as a
    receiver does."""
    from protocol import experience as E
    from protocol import messages as M

    shares = [M.ExperienceShare(episode=3, round=k, sender=4, reward=0.25,
                                experience=E.encode(averaged * (1 + k / 1024), "rle")) for k in range(MESSAGES)]
    wires = [M.encode(msg) for msg in shares]
    counts_of = getattr(M, "experience_of", lambda msg: E.decode(msg.experience))
    share = {"bytes": len(wires[0]), "encode_us": _cycled_us(M.encode, shares),
             "decode_us": _cycled_us(M.decode, wires),
             "receive_us": _cycled_us(lambda w: counts_of(M.decode(w)), wires)}
    say(f"{'ExperienceShare (averaged rle)':<34} {share['bytes']:6d} {share['encode_us']:10.1f} "
        f"{share['decode_us']:10.1f}")
    say(f"{'  receive: decode + its counts':<34} {'':>6} {'':>10} {share['receive_us']:10.1f}")
    return share


def _wire_forms(averaged, say: Callable[[str], None]) -> list[dict]:
    """The messages' wire form beside the other msgspec offers: each kind as a map of field names (same types,
    same checks), bytes and microseconds per decode of an Act, an ObserveAll of 15 and an averaged share."""
    import msgspec

    from protocol import experience as E
    from protocol import messages as M

    def as_map(cls):
        fields = [(f.name, f.type) for f in msgspec.structs.fields(cls)]
        return msgspec.defstruct(cls.__name__, fields, tag=cls.kind, frozen=True, forbid_unknown_fields=True)

    cases = [M.Act(episode=1200, step=37, module=2, action=4),
             M.ObserveAll(episode=1200, step=37, observations=list(range(0, 150, 10))),
             M.ExperienceShare(episode=1200, round=12, sender=2, reward=0.375,
                               experience=E.Payload.of(averaged, "rle"))]
    maps = {type(msg): as_map(type(msg)) for msg in cases}
    decoder = msgspec.msgpack.Decoder(maps[M.Act] | maps[M.ObserveAll] | maps[M.ExperienceShare],
                                      dec_hook=M.dec_hook)
    encoder = msgspec.msgpack.Encoder(enc_hook=M.enc_hook)
    rows = []
    for msg in cases:
        array = M.encode(msg)
        mapped = encoder.encode(maps[type(msg)](*(getattr(msg, f) for f in msg.__struct_fields__)))
        row = {"kind": msg.kind, "array_bytes": len(array), "map_bytes": len(mapped),
               "array_decode_us": _us(lambda: M.decode(array), 2000),
               "map_decode_us": _us(lambda: decoder.decode(mapped), 2000)}
        rows.append(row)
        say(f"{msg.kind + ', array / map':<34} {row['array_bytes']:4d} / {row['map_bytes']:<4d}"
            f" {row['array_decode_us']:8.2f} / {row['map_decode_us']:.2f} us to decode")
    return rows


def bench_codec(*, repeat: int, say: Callable[[str], None] = print) -> dict:
    """The codecs', the messages' and one in-memory exchange's cost, said line by line; returns the figures."""
    from protocol import experience as E

    own, averaged = samples()
    own_counts = E.counts_from_history(own)
    rows = int((averaged.sum(axis=1) > 0).sum())
    say(f"own: T = {len(own)}, {int((own_counts.sum(axis=1) > 0).sum())} observations; "
        f"averaged: {rows} observations, {int((averaged > 0).sum())} counts")
    say(f"{'what':<34} {'bytes':>6} {'encode us':>10} {'decode us':>10}")
    codecs = _codecs(own, own_counts, averaged, repeat, say)
    share = _messages(averaged, say)
    forms = _wire_forms(averaged, say)
    rounds, seconds = exchange_in_memory()
    say(f"agree-rc exchange, 15 modules (3 x 5) over the in-memory bus, wire form: {rounds} rounds, "
        f"{seconds / rounds * 1e3:.2f} ms per round for all modules and the clock, one process")
    return {"repeat": repeat, "codecs": codecs, "experience_share": share, "wire_forms": forms,
            "exchange": {"modules": 15, "rounds": rounds, "ms_per_round": seconds / rounds * 1e3}}
