"""The error for bad input from the person at the keyboard, raised by the command line and the rooms doing its work.

Core object: ``UserError``. ``coordinator.cli.main`` prints it (and the
scenario, experiment and analysis errors) as one line and exits with status
2. It lives outside ``coordinator.cli`` so that the rooms a command calls
(runs, faults, bench) can refuse their input without importing the command
line, which imports them.
"""


class UserError(Exception):
    """Bad input from the person at the keyboard: printed as one line, exit status 2."""
