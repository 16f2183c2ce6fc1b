"""The CLI's error for bad input from the person at the keyboard.

Core object: ``UserError``. ``coordinator.cli.main`` prints it (and the
scenario, experiment and analysis errors) as one line and exits with status 2.
It has a module of its own so that command modules can raise it without
importing the entry point (``python -m coordinator.cli.main`` would otherwise
hold two copies of the class).
"""


class UserError(Exception):
    """Bad input from the person at the keyboard: printed as one line, exit status 2."""
