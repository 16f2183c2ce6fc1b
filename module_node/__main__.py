"""``python -m module_node``: one robot module process (see module_node.process).

Before anything imports numpy or a kernel: OpenBLAS gets one thread (a
module multiplies no matrices; by default it starts one per core) and the
kernels are deferred (``protocol.jit.defer_compilation``), so that a module
whose condition puts no counters on the wire never loads numba.
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from protocol import jit  # noqa: E402  (after the environment it reads)

jit.defer_compilation()

from module_node.process import main  # noqa: E402  (after the deferral)

sys.exit(main())
