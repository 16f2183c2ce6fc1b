"""Pages of the docs generated from the code, so they cannot drift: the source tree's layout.

``python -m coordinator.reference`` writes them; a test fails when one is stale.
"""
