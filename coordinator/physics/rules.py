"""Sliding-square motion rules, compiled once and shared by every driver.

Core objects: the direction tables ``DX``/``DY`` (action index -> offset), the
cell codes ``FREE``/``GROUND`` and the compiled rule functions ``observe`` (and
``observe_all``), ``is_legal`` and ``apply_move``. The ``Lattice`` class and the fast engine
both call these functions, so there is exactly one copy of each rule.

A state is an int32 grid plus an N x 2 int array of module positions in grid
coordinates. Grid values: ``FREE`` (0), ``GROUND`` (-1), or ``id + 1`` for a
module. Callers keep a one-cell border of free (or ground) cells around every
module, so no rule ever indexes outside the grid.
"""

import numpy as np

from protocol.experience_kernels import N_ACTIONS, N_OBSERVATIONS
from protocol.jit import njit

# ---------------------------------------------------------------------------
# Directions: action index -> (dx, dy). Index 0 is NOP; 1..8 go clockwise
# from north, as docs/model.md, "The world".
NOP, N, NE, E, SE, S, SW, W, NW = range(9)
DX = np.array([0, 0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)
DY = np.array([0, 1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)
ACTION_NAMES = ("NOP", "N", "NE", "E", "SE", "S", "SW", "W", "NW")

FREE = 0
GROUND = -1

# Straight moves slide along a face: the two perpendicular directions for
# each of N, E, S, W (indexed by action).
PERP_A = np.array([0, E, 0, N, 0, E, 0, N, 0], dtype=np.int64)
PERP_B = np.array([0, W, 0, S, 0, W, 0, S, 0], dtype=np.int64)
# Diagonal moves pivot around a corner: the two orthogonal components.
DIAG_U = np.array([0, 0, N, 0, S, 0, S, 0, N], dtype=np.int64)
DIAG_V = np.array([0, 0, E, 0, E, 0, W, 0, W], dtype=np.int64)


@njit
def _occupied(grid, x, y):
    return grid[x, y] != FREE


@njit
def observe(grid, positions, i):
    """8-bit observation of module i: bit k-1 set iff cell p + dir(k) is occupied."""
    x = positions[i, 0]
    y = positions[i, 1]
    o = 0
    for k in range(1, 9):
        if grid[x + DX[k], y + DY[k]] != FREE:
            o |= 1 << (k - 1)
    return o


@njit
def observe_all(grid, positions, out):
    """Every module's observation into out (length N), one ``observe`` call each."""
    for i in range(positions.shape[0]):
        out[i] = observe(grid, positions, i)


@njit
def _locally_legal(grid, x, y, a):
    """The face/corner rule for action a at (x, y), before connectivity."""
    if a == NOP:
        return True
    tx = x + DX[a]
    ty = y + DY[a]
    if _occupied(grid, tx, ty):
        return False
    if a == N or a == E or a == S or a == W:
        for s in (PERP_A[a], PERP_B[a]):
            if _occupied(grid, x + DX[s], y + DY[s]) and _occupied(
                grid, x + DX[s] + DX[a], y + DY[s] + DY[a]
            ):
                return True
        return False
    u = DIAG_U[a]
    v = DIAG_V[a]
    pu = _occupied(grid, x + DX[u], y + DY[u])
    pv = _occupied(grid, x + DX[v], y + DY[v])
    return pu != pv


@njit
def connected(grid, positions):
    """True when all modules form one face-connected group (ground does not connect)."""
    n = positions.shape[0]
    if n <= 1:
        return True
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    seen[0] = True
    stack[0] = 0
    top = 1
    reached = 1
    while top > 0:
        top -= 1
        j = stack[top]
        x = positions[j, 0]
        y = positions[j, 1]
        for k in (N, E, S, W):
            c = grid[x + DX[k], y + DY[k]]
            if c > 0 and not seen[c - 1]:
                seen[c - 1] = True
                stack[top] = c - 1
                top += 1
                reached += 1
    return reached == n


@njit
def _move(grid, positions, i, x, y, tx, ty):
    grid[x, y] = FREE
    grid[tx, ty] = i + 1
    positions[i, 0] = tx
    positions[i, 1] = ty


@njit
def _try_move(grid, positions, i, a, keep):
    """Whether the (non-NOP) action a of module i is legal; with keep, a legal move stays applied."""
    x = positions[i, 0]
    y = positions[i, 1]
    if not _locally_legal(grid, x, y, a):
        return False
    tx = x + DX[a]
    ty = y + DY[a]
    _move(grid, positions, i, x, y, tx, ty)
    ok = connected(grid, positions)
    if not (ok and keep):
        _move(grid, positions, i, tx, ty, x, y)
    return ok


@njit
def is_legal(grid, positions, i, a):
    """Whether module i may take action a now (NOP is always legal)."""
    return a == NOP or _try_move(grid, positions, i, a, False)


@njit
def apply_move(grid, positions, i, a):
    """Apply action a of module i if legal; return True when the module moved."""
    return a != NOP and _try_move(grid, positions, i, a, True)


@njit
def face_neighbours(grid, positions, i, out):
    """Write module i's face-neighbour ids (N, E, S, W order) into out; return the count."""
    x = positions[i, 0]
    y = positions[i, 1]
    n = 0
    for k in (N, E, S, W):
        c = grid[x + DX[k], y + DY[k]]
        if c > 0:
            out[n] = c - 1
            n += 1
    return n
