"""Link impairment and the fault plan: seeded, reproducible, and doing what they say."""

import numpy as np
import pytest

from coordinator.faults.fault_plan import plan
from protocol.impairment import Impairment
from scenarios.loader import load_text


def test_no_impairment_delivers_everything_in_order():
    imp = Impairment(np.random.default_rng(0))
    for k in range(5):
        imp.send(bytes([k]), now=0.0)
    assert imp.due(0.0) == [bytes([k]) for k in range(5)]
    assert imp.next_due() is None


def test_loss_rate_and_reproducibility():
    def dropped(seed):
        imp = Impairment(np.random.default_rng(seed), loss=0.2)
        for k in range(2000):
            imp.send(b"x", 0.0)
        return imp.dropped, len(imp.due(0.0))

    d, delivered = dropped(1)
    assert d + delivered == 2000 and 300 < d < 500
    assert dropped(1) == (d, delivered)


def test_a_fixed_latency_delays_every_message_by_it_in_order():
    imp = Impairment(np.random.default_rng(3), latency_ms=5.0)
    assert imp.active
    for k in range(20):
        imp.send(bytes([k]), now=k * 0.001)
    assert imp.due(0.0049) == []
    assert imp.due(0.0155) == [bytes([k]) for k in range(11)]
    assert imp.next_due() == pytest.approx(0.016)
    assert imp.due(1.0) == [bytes([k]) for k in range(11, 20)]


def test_duplicates_delays_and_reordering():
    imp = Impairment(np.random.default_rng(2), duplicate=1.0)
    imp.send(b"a", 0.0)
    assert imp.due(0.0) == [b"a", b"a"]
    imp = Impairment(np.random.default_rng(2), delay_ms=10.0)
    for k in range(50):
        imp.send(bytes([k]), 0.0)
    early = imp.due(0.005)
    assert 5 < len(early) < 45  # uniform delays over 0..10 ms
    assert 0.005 < imp.next_due() < 0.010
    late = imp.due(0.010)
    assert sorted(early + late) == [bytes([k]) for k in range(50)]
    assert imp.next_due() is None
    imp = Impairment(np.random.default_rng(2), reorder=1.0)
    imp.send(b"first", 0.0)  # held back
    imp.send(b"second", 0.0)  # goes out, the held one right behind
    assert imp.due(0.0) == [b"second", b"first"]
    imp.send(b"late", 1.0)
    assert imp.due(1.0) == [] and imp.due(1.0 + 0.006) == [b"late"]


def test_bad_probabilities_are_our_misuse():
    with pytest.raises(ValueError, match="loss"):
        Impairment(np.random.default_rng(0), loss=2.0)


FAULTS = """
[[faults.events]]
kind = "kill"
duration = 2
[[faults.events]]
kind = "hang"
module = 4
episode = 3
step = 7
[[faults.events]]
kind = "partition"
group = [0, 1]
episode = 5
duration = 3
"""


def test_fault_plan_is_seeded_and_resolves_random_fields():
    faults = load_text(FAULTS).faults
    a = plan(faults, seed=1, run=0, modules=6, episodes=20, steps=10)
    assert a == plan(faults, seed=1, run=0, modules=6, episodes=20, steps=10)
    kill, hang, part = a
    assert 0 <= kill.module < 6 and 1 <= kill.episode < 20 and 0 <= kill.step < 10
    assert kill.until == kill.episode + 2
    assert (hang.module, hang.episode, hang.step, hang.until) == (4, 3, 7, None)
    assert (part.module, part.group, part.until) == (-1, (0, 1), 8)
    others = [plan(faults, seed=s, run=0, modules=6, episodes=20, steps=10)[0] for s in range(2, 8)]
    assert any(o != kill for o in others)


def test_fault_plan_refuses_what_cannot_happen():
    faults = load_text('[[faults.events]]\nkind = "kill"\nmodule = 9\n').faults
    with pytest.raises(ValueError, match="module = 9"):
        plan(faults, seed=0, run=0, modules=6, episodes=10, steps=5)
