"""``python -m module_node``: one robot module process (see module_node.process).

Before anything imports numpy or a kernel, ``module_node.preload.prepare``
gives OpenBLAS one thread and defers the kernels.
"""

import sys

from module_node.preload import prepare

prepare()

from module_node.process import main  # noqa: E402  (after the deferral)

sys.exit(main())
