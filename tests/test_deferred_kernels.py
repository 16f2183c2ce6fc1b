"""A module process's kernels uncompiled (``protocol.jit.defer_compilation``): the same bits, and no numba.

The learner's work in a fresh process that deferred compilation is set
beside the same work compiled in this one: every action and every bit of
theta must agree. The zenoh equivalence tests (tests/test_zenoh_runtime.py,
tests/test_full_stack.py) check whole runs of such processes against the
engine.
"""

import subprocess
import sys
from pathlib import Path

import pytest

from tests.learner_trace import learner_trace

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent


def test_uncompiled_learner_gives_the_compiled_bits_without_numba():
    code = ("from protocol import jit; jit.defer_compilation()\n"
            "import sys; from tests.learner_trace import learner_trace\n"
            "print(learner_trace(), 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    trace, numba_loaded = out.stdout.split()
    assert numba_loaded == "False"
    assert trace == learner_trace()
