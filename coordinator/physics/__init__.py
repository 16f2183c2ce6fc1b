"""The sliding-square lattice: the motion rules every driver shares."""
