"""The agreement rules both sides compute: the pairwise matching, its convergence streak, the reports, the trimmed
combination.

Core objects: ``partner_face`` (the pairwise matching rule, compiled),
``PAIRWISE_STREAK``, ``REPORT_EVERY`` (which rounds a module reports:
the engine counts their bytes) and ``trim_keep`` (which values a robust combination
keeps, ``agreement.trim``). The exchange cores (``module_node.averaging``) and the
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


TRIM_DEGREE = 3
"""A trimmed combination trims only among this many values or more (2F + 1 against F = 1 faulty neighbour)."""


@njit(plain=True)
def trim_keep(own, values, count, keep, always):
    """Fill keep[:count] with the values[:count] a trimmed combination keeps; return how many.

    With fewer than TRIM_DEGREE values every one is kept. Otherwise the
    largest (the first of equals) is dropped if it exceeds own, then the
    smallest of the rest if it is below own (W-MSR with F = 1: a value
    between one's own and the others' cannot be told from an honest one);
    with always, both are dropped whatever own is (a trimmed mean).
    """
    for k in range(count):
        keep[k] = True
    if count < TRIM_DEGREE:
        return count
    kept = count
    hi = 0
    for k in range(1, count):
        if values[k] > values[hi]:
            hi = k
    if always or values[hi] > own:
        keep[hi] = False
        kept -= 1
    lo = -1
    for k in range(count):
        if keep[k] and (lo < 0 or values[k] < values[lo]):
            lo = k
    if always or values[lo] < own:
        keep[lo] = False
        kept -= 1
    return kept
