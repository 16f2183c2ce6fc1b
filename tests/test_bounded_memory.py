"""What a long run keeps in memory does not grow with its episodes: the coordinator's core and the module nodes.

A soak of an hour over zenoh judges the processes' memory by its slope; here
the same question is asked of the sans-IO cores in this process, where it
can be answered to the byte: ``tracemalloc`` counts what the coordinator's
core, the module nodes and the protocol code hold after a warm-up, and again
after many more episodes of an in-memory run. What the in-memory driver
itself keeps (rows, checkpoints, events, lines) is its own and emptied
before each count. The timing's durations are kept as a histogram
(``coordinator.core.tally.Durations``): their median against numpy's.
"""

import gc
import tracemalloc

import numpy as np
import pytest

from coordinator.core.tally import BIN_RATIO, Durations
from coordinator.simulation.memory_stack import MemoryStack, untimed_config

WARM_UP = 20
MORE = 60
KEPT_PER_EPISODE = 32
"""Bytes an episode may leave behind on average (a list of its 5 step durations alone would be 160)."""
OURS = ["*/coordinator/core/*", "*/coordinator/physics/*", "*/module_node/*", "*/protocol/*"]


def _held(stack: MemoryStack) -> int:
    """Bytes held now by objects allocated in our cores (the driver's own records emptied first)."""
    for kept in (stack.rows, stack.states, stack.events, stack.lines):
        kept.clear()
    stack.agreed.clear()
    gc.collect()
    snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(True, f) for f in OURS])
    return sum(t.size for t in snap.traces)


@pytest.mark.parametrize("condition", ["agree-rc", "central"])
def test_the_cores_hold_no_more_after_many_more_episodes(small, condition):
    s = small(WARM_UP + 4 * MORE + 5, 5, modules=4, width=2, max_rounds=30)
    # central keeps the shared updates of a window of episodes for modules that rejoin: one shorter than the warm-up
    config = untimed_config(s, condition, seed=0, run=0, checkpoint_every=1, catch_up_episodes=WARM_UP // 2)
    stack = MemoryStack(config, seed=1)
    played = stack.core.tally.episode_seconds
    held = []
    tracemalloc.start()
    try:
        for k in range(5):
            stack.run_until(lambda: played.count >= WARM_UP + k * MORE)
            held.append(_held(stack))
    finally:
        tracemalloc.stop()
    # The first window is the run settling (caches, dicts grown once); of the three after it, what was in
    # flight at one count can be more than at the next, but what is kept per episode is in every one.
    more = [b - a for a, b in zip(held[1:], held[2:])]
    assert min(more) < KEPT_PER_EPISODE * MORE, f"{more} bytes more in three windows of {MORE} episodes"


def test_durations_give_numpy_s_median_to_half_a_bin_and_the_exact_mean():
    rng = np.random.default_rng(3)
    seconds = np.concatenate([rng.lognormal(np.log(0.004), 0.5, 20_001), np.zeros(50)])
    d = Durations()
    for x in seconds:
        d.add(float(x))
    assert d.count == len(seconds)
    assert d.mean() == pytest.approx(seconds.mean(), rel=1e-12)
    half_bin = np.sqrt(BIN_RATIO) - 1
    for n in (1, 2, 7, 1000, len(seconds)):  # odd and even counts
        d = Durations()
        for x in seconds[-n:]:
            d.add(float(x))
        assert d.median() == pytest.approx(np.median(seconds[-n:]), rel=half_bin, abs=0)
    assert Durations().median() is None and Durations().mean() is None


def test_durations_hold_bins_not_values():
    d = Durations()
    for k in range(200_000):
        d.add(0.001 + (k % 997) * 1e-4)  # 1 ms to 100 ms, 200 000 times
    assert d.count == 200_000
    assert d.held() <= np.log(100) / np.log(BIN_RATIO) + 2
