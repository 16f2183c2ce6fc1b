"""The agreement rules both sides compute: the pairwise matching, its convergence streak, the reports.

Core objects: ``partner_face`` (the pairwise matching rule, compiled),
``PAIRWISE_STREAK`` and ``REPORT_EVERY`` (which rounds a module reports:
the engine counts their bytes). The exchange cores (``module_node.averaging``) and the
fast engine (``coordinator.engine.exchange_math``) both import them from
here, so the rule has one copy; docs/explanation/agreement.md gives the semantics.
"""

from protocol.jit import njit

PAIRWISE_STREAK = 4
"""Pairwise averaging: passing rounds in a row before a module reports converged (a full cycle of matchings)."""
REPORT_EVERY = 8
"""A round a module did not converge in is reported only if its number + 1 is a multiple of this
(the clock's progress and the coordinator's silence watch; docs/explanation/agreement.md)."""


@njit(plain=True)
def partner_face(r, x_parity, y_parity):
    """The face (0 N, 1 E, 2 S, 3 W) of a module's partner in pairwise round r.

    Matching r mod 4: 0, east-west pairs whose west cell has even x; 1, odd x;
    2, north-south pairs whose south cell has even y; 3, odd y.
    """
    match = r & 3
    if match < 2:
        return 1 if x_parity == match else 3
    return 0 if y_parity == match - 2 else 2
