"""What a module process sets before it imports numpy or any kernel.

Core object: ``prepare``, called first by ``python -m module_node`` and by
the launcher's fork server (``coordinator.processes.fork_server``), whose
forked children are module processes too.

OpenBLAS gets one thread (a module multiplies no matrices; by default it
starts one per core) and the kernels are deferred
(``protocol.jit.defer_compilation``), so that a module whose condition puts
no counters on the wire never loads numba.
"""

import os


def prepare() -> None:
    """Set the environment and defer the kernels; must come before numpy or a kernel is imported."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from protocol import jit  # after the environment it reads

    jit.defer_compilation()
