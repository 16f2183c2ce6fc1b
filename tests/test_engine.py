"""The fast engine computes what the plain reference driver computes, and is deterministic."""

import numpy as np
import pytest

from coordinator.checks import assert_same_run
from coordinator.engine.local import run_local
from tests.reference import reference_run


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
@pytest.mark.parametrize("condition", ["dgaps", "dgaps-mean", "central"])
def test_engine_equals_reference_driver(condition, schedule, small):
    scenario = small(steps=12, width=2, schedule=schedule, fast_learning=True)
    ref = reference_run(scenario, condition, seed=3, run=1, episodes=25)
    res = run_local(scenario, condition, seed=3, run=1, episodes=25, record_actions=True)
    assert_same_run(res, ref, theta_tol=1e-12)  # actions, dx; theta
    assert np.abs(res.theta).max() > 0  # it learned something


def test_chunking_does_not_change_the_run(monkeypatch, small):
    scenario = small(steps=12, width=2, fast_learning=True)
    whole = run_local(scenario, "dgaps", seed=5, episodes=30)
    import coordinator.engine.local as engine

    monkeypatch.setattr(engine, "CHUNK", 7)
    pieces = run_local(scenario, "dgaps", seed=5, episodes=30)
    assert np.array_equal(whole.dx, pieces.dx)
    assert np.array_equal(whole.theta, pieces.theta)


def test_runs_and_seeds_are_different_streams(small):
    scenario = small(steps=12, width=2, fast_learning=True)
    a = run_local(scenario, "dgaps", seed=1, run=0, episodes=10).dx
    assert not np.array_equal(a, run_local(scenario, "dgaps", seed=2, run=0, episodes=10).dx)
    assert not np.array_equal(a, run_local(scenario, "dgaps", seed=1, run=1, episodes=10).dx)
    assert np.array_equal(a, run_local(scenario, "dgaps", seed=1, run=0, episodes=10).dx)
