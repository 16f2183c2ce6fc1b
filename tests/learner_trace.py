"""A learner's work hashed: run both in this process and in a fresh one that deferred compilation."""

import hashlib

import numpy as np


def learner_trace() -> str:
    """Episodes of decisions and updates with a skewed theta and large betas: actions and theta, hashed."""
    from module_node.learner import Learner
    from module_node.gaps import gaps_update

    rng = np.random.default_rng(7)
    learner = Learner(np.random.default_rng(11), rng.normal(0.0, 3.0, (256, 9)))
    actions = []
    for episode in range(12):
        learner.begin(episode, alpha=0.1, beta=rng.uniform(0.5, 40.0), steps=50)
        for step in range(50):
            actions.append(learner.decide(step, int(rng.integers(256))))
        learner.update(float(rng.normal()))
    summed = gaps_update(learner.theta, learner.counts() * 0.75, reward=-1.5, alpha=0.2, beta=7.0)
    h = hashlib.sha256(np.asarray(actions, dtype=np.int64).tobytes())
    h.update(learner.theta.tobytes())
    h.update(summed.tobytes())
    return h.hexdigest()
