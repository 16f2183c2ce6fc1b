"""A module process's kernels uncompiled (``protocol.jit.defer_compilation``): the same bits, and no numba.

The learner's work in a fresh process that deferred compilation is set
beside the same work compiled in this one: every action and every bit of
theta must agree. The zenoh equivalence tests (tests/test_zenoh_runtime.py,
tests/test_full_stack.py) check whole runs of such processes against the
engine.
"""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent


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


def test_uncompiled_learner_gives_the_compiled_bits_without_numba():
    code = ("from protocol import jit; jit.defer_compilation()\n"
            "import sys; from tests.test_deferred_kernels import learner_trace\n"
            "print(learner_trace(), 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    trace, numba_loaded = out.stdout.split()
    assert numba_loaded == "False"
    assert trace == learner_trace()
