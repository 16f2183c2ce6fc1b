"""``python -m module_node``: one robot module process (see module_node.process)."""

import sys

from module_node.process import main

sys.exit(main())
