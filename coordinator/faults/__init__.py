"""Faults: the coordinator's requests to the launcher, a run's resolved fault plan, storms of faults."""
