"""The test suite: fast sans-IO tests and slow tests that start real processes, zenoh sessions, namespaces or Dask."""
