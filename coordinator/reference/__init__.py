"""Pages of the docs generated from the code, so they cannot drift.

Core objects: ``PAGES``, one module per page, each with ``PAGE`` (its path)
and ``render(root)`` (its text): the source tree's layout, the command line
from the argparse parsers, the scenario keys from the loader, the conditions
from their table, the messages from their classes, the files of a run
directory, and the performance figures from the benchmark records in
``benchmarks/``. ``python -m coordinator.reference`` writes them; a test
fails when one is stale.
"""

from coordinator.reference import cli, conditions, layout, messages, performance, run_directory, scenario

PAGES = (layout, cli, scenario, conditions, messages, run_directory, performance)
