"""The analysis rooms' error: inputs that cannot be analysed.

Core object: ``AnalysisError``, raised by ``coordinator.analysis`` for a run
directory that is not one, a policy that is missing, a bad trial count or
seed. Its message is one line naming the input at fault. Analysis code never
imports the CLI; the CLI prints this error as one line with exit status 2.
"""


class AnalysisError(Exception):
    """An input the analysis cannot use; the message names it."""
