"""The fast engine computes what the plain reference driver computes, and is deterministic."""

import numpy as np
import pytest

from coordinator.checks import assert_same_run
from coordinator.engine.local import run_local
from scenarios.loader import load, replace
from tests.reference import reference_run


def small(schedule: str, modules: int = 6, width: int = 2, steps: int = 12):
    s = load("locomotion-15")
    s = replace(s, "robot", modules=modules, width=width)
    s = replace(s, "episode", steps=steps, schedule=schedule)
    # A large learning rate makes the policy move within a few episodes.
    return replace(s, "learning", alpha_start=0.5, alpha_end=0.2, alpha_decay=20)


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
@pytest.mark.parametrize("condition", ["dgaps", "dgaps-mean", "central"])
def test_engine_equals_reference_driver(condition, schedule):
    scenario = small(schedule)
    ref = reference_run(scenario, condition, seed=3, run=1, episodes=25)
    res = run_local(scenario, condition, seed=3, run=1, episodes=25, record_actions=True)
    assert_same_run(res, ref, theta_tol=1e-12)  # actions, dx; theta
    assert np.abs(res.theta).max() > 0  # it learned something


def test_chunking_does_not_change_the_run(monkeypatch):
    scenario = small("sequential")
    whole = run_local(scenario, "dgaps", seed=5, episodes=30)
    import coordinator.engine.local as engine

    monkeypatch.setattr(engine, "CHUNK", 7)
    pieces = run_local(scenario, "dgaps", seed=5, episodes=30)
    assert np.array_equal(whole.dx, pieces.dx)
    assert np.array_equal(whole.theta, pieces.theta)


def test_runs_and_seeds_are_different_streams():
    scenario = small("sequential")
    a = run_local(scenario, "dgaps", seed=1, run=0, episodes=10).dx
    assert not np.array_equal(a, run_local(scenario, "dgaps", seed=2, run=0, episodes=10).dx)
    assert not np.array_equal(a, run_local(scenario, "dgaps", seed=1, run=1, episodes=10).dx)
    assert np.array_equal(a, run_local(scenario, "dgaps", seed=1, run=0, episodes=10).dx)
