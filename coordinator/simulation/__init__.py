"""A whole run in memory: the in-memory bus and the stack of a core and N module nodes, in virtual time."""
