"""Learning runs written to run directories: one run's command, a grid's cells, a process pool, zenoh, a Dask cluster.

``claim`` says whether an output directory may take a run or a grid;
``learning`` is the whole of ``dgaps run`` once its flags are read;
``local`` runs the engine over a process pool, ``over_zenoh`` the runtime,
``cluster`` a Dask cluster; ``grid`` runs an experiment's or a sweep's
cells; ``summary`` writes a run directory's summary.json.
"""
