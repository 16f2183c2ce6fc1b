"""The whole distributed stack in memory equals the engine: coordinator core, module nodes, learners, cores.

``coordinator.simulation.memory_stack.MemoryStack`` wires the coordinator's
sans-IO core to one ``ModuleNode`` per module (its ``Learner``, its exchange
core, the run's streams) over in-memory links that carry every message
encoded, with virtual time. For every condition under both schedules the
run must be ``run_local``'s (``coordinator.checks.assert_same_run``: the same
actions, dx, moves and rounds, theta within 1e-9); a module lost mid-run
must be an inert block exactly as in the reference driver; a run resumed
from the coordinator's and the modules' checkpoints must finish as the run
that never stopped. No process, no socket.
"""

import numpy as np
import pytest

from coordinator.checks import assert_same_run
from coordinator.engine.local import run_local
from coordinator.core.coordinator_core import CoordinatorConfig
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from scenarios.conditions import CONDITIONS
from tests.reference import reference_run

EPISODES = 12
SEED = 11
AGREEMENT = ("agreement.tolerance=1e-3", "agreement.gossip_rounds=12")


def config(s, condition: str, **kw) -> CoordinatorConfig:
    return untimed_config(s, condition, seed=SEED, run=2, record_actions=True, **kw)


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_the_stack_in_memory_is_the_engine(condition, schedule, small):
    s = small(EPISODES, 8, width=2, schedule=schedule, fast_learning=True, max_rounds=60, settings=AGREEMENT)
    stack = MemoryStack(config(s, condition), seed=5, clock_first=condition == "flood-id")
    got = stack.run()
    want = run_local(s, condition, seed=SEED, run=2, record_actions=True)
    assert_same_run(got, want, theta_tol=1e-9)
    assert np.abs(want.theta).max() > 0.1  # it learned: the comparison is not of zeros
    assert stack.core.tally.rejected == {}  # every message was welcome
    assert [r.episode for r in stack.rows] == list(range(EPISODES))


@pytest.mark.parametrize("condition", ["dgaps", "dgaps-mean"])
def test_a_module_lost_mid_run_is_an_inert_block(condition, small):
    s = small(EPISODES, 8, width=2, fast_learning=True, max_rounds=60, settings=AGREEMENT)
    lost = (4, 3, 5)  # module 4 dies as step 5 of episode 3 begins
    stack = MemoryStack(config(s, condition, checkpoint_every=1), seed=2, kill_at=lost)
    got = stack.run()
    assert_same_run(got, reference_run(s, condition, seed=SEED, run=2, episodes=EPISODES, lost=lost), theta_tol=1e-12)
    assert (got.actions[3, 5:, 4] == -1).all() and (got.actions[4:, :, 4] == -1).all()
    [event] = [ev for ev in stack.events if ev["event"] == "lost"]
    assert (event["module"], event["episode"], event["step"], event["how"]) == (4, 3, 5, "liveliness")
    assert stack.core.members.lost.keys() == {4}


@pytest.mark.parametrize("condition", ["agree-rc", "gossip"])
def test_a_run_resumed_from_checkpoints_is_the_run_that_never_stopped(condition, small):
    s = small(EPISODES, 8, width=2, fast_learning=True, max_rounds=60, settings=AGREEMENT)
    first = MemoryStack(config(s, condition, checkpoint_every=4), seed=3)
    first.run_until(lambda: len(first.states) == 2 and len(first.rows) >= 9)  # the coordinator dies in episode 9
    assert first.states[-1]["episodes_done"] == 8
    resumed = MemoryStack.resume(config(s, condition, checkpoint_every=4, resume=True), first, seed=4)
    got = resumed.run()
    want = run_local(s, condition, seed=SEED, run=2, record_actions=True)
    assert (got.actions[:8] == -1).all()  # not played again: episodes 0..7 stand as the journal has them
    got.actions = got.actions[8:]
    want.actions = want.actions[8:]
    assert_same_run(got, want, theta_tol=1e-9)
    assert [ev["event"] for ev in resumed.events] == ["resumed"]
