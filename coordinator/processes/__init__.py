"""The processes of a run: the launcher, the fork server, lines from pipes, memory and threads from /proc."""
