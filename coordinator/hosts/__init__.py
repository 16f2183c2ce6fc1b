"""Runs over several hosts: the hosts file, the host agent, the launcher's end of the agents."""
