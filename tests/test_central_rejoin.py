"""Rejoin under central: a module that was lost and comes back acts on the current shared policy.

Every module holds a copy of central's one shared theta and applies the
coordinator's summed update each episode; a module lost for some episodes
missed those updates. When it rejoins, its Hello says how many it applied and
the coordinator sends it the ones it missed (``SharedUpdate``), in order,
before its first episode back: its copy is then the others', bit for bit.
In memory first (deterministic), then over zenoh with a kill + restart and
a hang + continue.
"""

import numpy as np
import pytest

from coordinator.processes.launcher import LaunchOptions, launch_run
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from module_node import checkpoint

pytestmark = pytest.mark.timeout(240)

SEED = 11


def test_a_restarted_module_catches_up_with_the_shared_theta_in_memory(small):
    s = small(12, 8, width=2, fast_learning=True, max_rounds=60,
              settings=["agreement.tolerance=1e-3", "agreement.gossip_rounds=12"])
    config = untimed_config(s, "central", seed=SEED, run=2, record_actions=True, checkpoint_every=2)
    stack = MemoryStack(config, seed=7, kill_at=(2, 3, 4))
    stack.run_until(lambda: len(stack.rows) >= 6)
    assert stack.saved[2].episodes_done == 2  # its checkpoint is older than its death
    before = stack.saved[2].theta.copy()
    stack.restart(2)
    result = stack.run()
    [rejoined] = [ev for ev in stack.events if ev["event"] == "rejoined"]
    assert rejoined["module"] == 2 and rejoined["caught_up_from"] == 2
    for i in range(stack.n):
        assert np.array_equal(stack.nodes[i].learner.theta, result.theta), i  # one shared theta, every copy
    assert not np.array_equal(before, result.theta)
    assert (result.actions[rejoined["episode"]:, :, 2] >= 0).all()  # it took part again
    assert stack.core.members.behind == set()
    assert stack.core.tally.rejected == {}


def test_a_module_back_after_more_episodes_than_the_window_keeps_its_copy_behind(small):
    s = small(12, 8, width=2, fast_learning=True)
    config = untimed_config(s, "central", seed=SEED, run=2, checkpoint_every=2, catch_up_episodes=1)
    stack = MemoryStack(config, seed=7, kill_at=(2, 3, 4))
    stack.run_until(lambda: len(stack.rows) >= 6)
    stack.restart(2)  # from its checkpoint of 2 episodes: 4 or more missed, 1 held
    result = stack.run()
    [rejoined] = [ev for ev in stack.events if ev["event"] == "rejoined"]
    assert rejoined["caught_up_from"] is None
    assert stack.core.members.behind == {2}
    assert list(stack.core.shared_updates) == [11]  # the last episode's only
    assert not np.array_equal(stack.nodes[2].learner.theta, result.theta)
    for i in set(range(stack.n)) - {2}:
        assert np.array_equal(stack.nodes[i].learner.theta, result.theta), i


@pytest.mark.slow
def test_over_zenoh_a_restarted_and_a_continued_module_act_on_the_current_shared_theta(tmp_path, small, assert_gone):
    s = small(9, max_rounds=8, events=[
        {"kind": "kill", "module": 2, "episode": 2, "step": 3, "duration": 2},
        {"kind": "hang", "module": 4, "episode": 4, "step": 5, "duration": 2}])
    options = LaunchOptions(checkpoint_every=1, reply_timeout=1.0, start_timeout=60.0)
    result = launch_run(s, "central", seed=SEED, run=0, out=tmp_path, options=options)
    rejoined = {ev["module"]: ev for ev in result.faults["events"] if ev["event"] == "rejoined"}
    assert sorted(rejoined) == [2, 4]
    assert rejoined[2]["caught_up_from"] == 2  # restarted from its checkpoint of 2 episodes
    assert rejoined[4]["caught_up_from"] is not None
    final = np.load(tmp_path / "run-0" / "theta.npy")
    for i in range(6):
        ckpt = checkpoint.load(tmp_path / "run-0", i)
        assert ckpt.episodes_done == 9 and np.array_equal(ckpt.theta, final), i
    assert_gone(result.pids, str(tmp_path))
