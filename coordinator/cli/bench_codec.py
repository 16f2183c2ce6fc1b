"""What the experience codecs and the exchange messages cost per call, in one table.

Core objects: ``samples`` (the payloads timed) and ``main``; run it as
``python -m coordinator.cli.bench_codec [--repeat K]``.

Two experiences: a typical own episode (T = 50, 16 distinct observations,
uniform actions: integer counts, mode 0) and an averaged table as agree-rc's
modules send it after a few neighbour-averaging rounds (about 40 rows,
counts divided by 3 twice: float64 mode). It prints microseconds per
encode, decode and merge, and per ``protocol.messages`` encode and decode of
an ``ExperienceShare`` carrying the averaged table, and per receive (decode
and the counts a core uses: ``messages.experience_of``, where it exists, else
a second ``experience.decode``); message calls each get a payload not seen
before, as a receiving module does. Last, one agree-rc exchange of 15
modules over ``coordinator.simulation.memory_bus`` (wire form: every message encoded
and decoded): the CPU that the protocol and the cores spend per round, the
part of a zenoh round that is ours. Numbers, not assertions:
the machine is shared, so compare rows of one run.
"""

import argparse
import sys
import time
import timeit

import numpy as np

from protocol import experience as E
from protocol import messages as M


def samples() -> tuple[np.ndarray, np.ndarray]:
    """(own T x 2 history, averaged 256 x 9 float64 table), from a fixed seed."""
    rng = np.random.default_rng(2024)
    pool = rng.choice(E.N_OBSERVATIONS, 60, replace=False)

    def episode(distinct: int) -> np.ndarray:
        obs = rng.choice(pool[rng.permutation(60)[:distinct]], 50)
        return np.stack([obs, rng.integers(0, E.N_ACTIONS, 50)], 1)

    own = episode(16)
    tables = [E.counts_from_history(episode(16)) for _ in range(5)]
    first = (tables[0] + tables[1] + tables[2]) / 3  # one round at degree 2
    return own, (first + tables[3] + tables[4]) / 3  # and a second


def exchange_in_memory() -> tuple[int, float]:
    """(rounds, seconds) of one agree-rc exchange of 15 own episodes on a 3 x 5 block (locomotion-15's agreement)."""
    from coordinator.core.exchange_clock import clock_for
    from coordinator.physics.lattice import Lattice
    from coordinator.simulation.memory_bus import Bus, exchange
    from module_node.cores import make_core
    from scenarios.loader import load

    agreement = load("locomotion-15").agreement
    lattice = Lattice([(x, y) for y in range(5) for x in range(3)])
    rng = np.random.default_rng(7)
    counts = [E.counts_from_history(np.stack([rng.choice(rng.choice(E.N_OBSERVATIONS, 16), 50), rng.integers(0, E.N_ACTIONS, 50)], 1))
              for _ in range(15)]
    rewards = rng.random(15)
    best = None
    for seed in range(3):  # the first warms up; the best of the others
        cores = {i: make_core("agree-rc", i, agreement) for i in range(15)}
        clock = clock_for("agree-rc", agreement)
        t0 = time.perf_counter()
        exchange(Bus(seed), cores, clock, 0, lattice, rewards, counts)
        elapsed = time.perf_counter() - t0
        if seed and (best is None or elapsed < best):
            best = elapsed
    return clock.rounds, best


def _us(fn, repeat: int) -> float:
    """Median microseconds per call of fn over 7 batches of ``repeat`` calls."""
    fn()
    times = timeit.repeat(fn, number=repeat, repeat=7)
    return sorted(times)[3] / repeat * 1e6


def _cycled_us(fn, items: list) -> float:
    """Median microseconds per call of fn on the next item, over 7 passes through the items."""
    def one_pass():
        for x in items:
            fn(x)

    one_pass()
    return sorted(timeit.repeat(one_pass, number=1, repeat=7))[3] / len(items) * 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.cli.bench_codec", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=300, metavar="K", help="calls per timed batch (default: 300)")
    args = p.parse_args(argv)
    own, averaged = samples()
    own_counts = E.counts_from_history(own)
    rows = int((averaged.sum(axis=1) > 0).sum())
    print(f"own: T = {len(own)}, {int((own_counts.sum(axis=1) > 0).sum())} observations; "
          f"averaged: {rows} observations, {int((averaged > 0).sum())} counts")
    print(f"{'what':<34} {'bytes':>6} {'encode us':>10} {'decode us':>10}")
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
    for name, value, scheme in cases:
        data = E.encode(value, scheme)
        enc = _us(lambda: E.encode(value, scheme), args.repeat)
        dec = _us(lambda: E.decode(data), args.repeat)
        print(f"{name:<34} {len(data):6d} {enc:10.1f} {dec:10.1f}", flush=True)
    a, b = E.encode(own, "rle"), E.encode(own_counts / 2, "rle")
    print(f"{'merge_halve of two own rle':<34} {len(E.merge_halve(a, b)):6d} "
          f"{_us(lambda: E.merge_halve(a, b), args.repeat):10.1f} {'':>10}")
    # Messages: every call sees a payload it has not seen before, as a receiver does.
    shares = [M.ExperienceShare(episode=3, round=k, sender=4, reward=0.25,
                                experience=E.encode(averaged * (1 + k / 1024), "rle")) for k in range(256)]
    wires = [M.encode(msg) for msg in shares]
    counts_of = getattr(M, "experience_of", lambda msg: E.decode(msg.experience))
    print(f"{'ExperienceShare (averaged rle)':<34} {len(wires[0]):6d} {_cycled_us(M.encode, shares):10.1f} "
          f"{_cycled_us(M.decode, wires):10.1f}")
    print(f"{'  receive: decode + its counts':<34} {'':>6} {'':>10} "
          f"{_cycled_us(lambda w: counts_of(M.decode(w)), wires):10.1f}")
    rounds, seconds = exchange_in_memory()
    print(f"agree-rc exchange, 15 modules (3 x 5) over the in-memory bus, wire form: {rounds} rounds, "
          f"{seconds / rounds * 1e3:.2f} ms per round for all modules and the clock, one process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
