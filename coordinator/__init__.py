"""Everything with a view of the whole robot: physics, the engine, the coordinator process, processes, faults, hosts, analysis and the command line."""
