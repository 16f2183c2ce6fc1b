"""module_node.node without processes: decisions as the engine makes them, re-asks, episode ends, bad input."""

import numpy as np
import pytest

from protocol.streams import module_stream
from module_node.cores import make_core
from module_node.gaps import policy_row, sample_row
from module_node.learner import Learner
from module_node.node import ModuleNode, Outgoing
from protocol.messages import COORDINATOR_ID
from protocol import experience
from protocol import messages as m
from protocol.errors import ProtocolError
from protocol.messages import Placement
from scenarios.loader import Agreement


def node(condition="dgaps", module=1, theta=None):
    core = make_core(condition, module, Agreement())
    return ModuleNode(module, condition, Learner(module_stream(5, 0, module), theta), core)


def test_decisions_use_the_modules_stream_one_uniform_per_step_and_a_reask_reuses_it():
    theta = np.random.default_rng(0).normal(size=(256, 9))
    n = node(theta=theta)
    n.handle(m.EpisodeStart(episode=0, alpha=0.1, beta=2.0, steps=3), 0.0)
    u = module_stream(5, 0, 1).random(3)
    probs = np.empty(9)

    def expected(o, t):
        policy_row(theta[o], 2.0, probs)
        return int(sample_row(probs, u[t]))

    out = n.handle(m.ObserveAll(episode=0, step=0, observations=[7, 40, 3]), 0.0)
    assert out == [Outgoing(COORDINATOR_ID, m.Act(episode=0, step=0, module=1, action=expected(40, 0)))]
    # Asked again for the same step with another observation: same uniform, record replaced.
    out = n.handle(m.Observe(episode=0, step=0, module=1, observation=200), 0.0)
    assert out[0].message.action == expected(200, 0)
    assert n.learner.observations[0] == 200
    out = n.handle(m.Observe(episode=0, step=1, module=1, observation=40), 0.0)
    assert out[0].message.action == expected(40, 1)


@pytest.mark.parametrize("condition, learns_from", [("dgaps", 2.0), ("dgaps-mean", 0.5)])
def test_episode_end_updates_with_own_or_mean_reward(condition, learns_from):
    a, b = node(condition), node(condition)
    for x in (a, b):
        x.handle(m.EpisodeStart(episode=0, alpha=0.1, beta=1.0, steps=2), 0.0)
        x.handle(m.ObserveAll(episode=0, step=0, observations=[0, 9]), 0.0)
        x.handle(m.ObserveAll(episode=0, step=1, observations=[0, 9]), 0.0)
    out = a.handle(m.EpisodeEnd(episode=0, module=1, reward=2.0, mean_reward=0.5), 0.0)
    assert [o.message for o in out] == [m.UpdateDone(episode=0, module=1)]
    b.learner.update(learns_from)
    assert np.array_equal(a.learner.theta, b.learner.theta)
    assert a.episodes_done == 1


def test_central_waits_for_the_coordinators_total():
    n = node("central")
    n.handle(m.EpisodeStart(episode=0, alpha=0.1, beta=1.0, steps=1), 0.0)
    n.handle(m.ObserveAll(episode=0, step=0, observations=[0, 9]), 0.0)
    out = n.handle(m.EpisodeEnd(episode=0, module=1, reward=1.0, mean_reward=0.25), 0.0)
    assert isinstance(out[0].message, m.ExperienceShare) and out[0].to == COORDINATOR_ID
    assert n.episodes_done == 0
    total = np.zeros((256, 9))
    total[9, 0] = 3.0
    done = n.handle(m.ExperienceShare(episode=0, round=0, sender=-1, reward=0.25,
                                      experience=experience.encode(total, "sparse")), 0.0)
    assert [o.message for o in done] == [m.UpdateDone(episode=0, module=1)]
    assert n.learner.theta[9, 0] > 0 and n.learner.theta[0].sum() == 0


def test_exchange_needs_its_placement_and_messages_out_of_place_are_rejected():
    n = node("agree-end")
    n.handle(m.EpisodeStart(episode=0, alpha=0.1, beta=1.0, steps=1), 0.0)
    n.handle(m.ObserveAll(episode=0, step=0, observations=[0, 9]), 0.0)
    with pytest.raises(ProtocolError, match="before its Placement"):
        n.handle(m.EpisodeEnd(episode=0, module=1, reward=1.0, mean_reward=0.5), 0.0)
    with pytest.raises(ProtocolError, match="episode 4"):
        n.handle(m.Observe(episode=4, step=0, module=1, observation=3), 0.0)
    with pytest.raises(ProtocolError, match="for module 2"):
        n.handle(m.Observe(episode=0, step=0, module=2, observation=3), 0.0)
    with pytest.raises(ProtocolError, match="only agree-step"):
        n.place(Placement(episode=0, step=0, module=1, faces=(0, -1, -1, -1), parity=(0, 0), displacement=1), 0.0)
    plain = node("dgaps")
    with pytest.raises(ProtocolError, match="exchanges nothing"):
        plain.handle(m.RewardShare(episode=0, round=0, sender=0, value=1.0), 0.0)
