"""Sliding-square motion rules, compiled once and shared by every driver.

Core objects: the direction tables ``DX``/``DY`` (action index -> offset), the
cell codes ``FREE``/``GROUND`` and the compiled rule functions ``observe`` (and
``observe_all``), ``is_legal`` and ``apply_move`` (``apply_observed`` when the mover's
observation is at hand). The ``Lattice`` class and the fast engine both call
these functions, so there is exactly one copy of each rule; the tables
``LOCALLY_LEGAL`` and ``RING_KEEPS`` are read off those rules.

Every caller keeps the robot face-connected between moves (it starts so and
only connected moves stay applied), so a move needs no search of the whole
robot when a look at the mover's two 3 x 3 neighbourhoods settles it
(``RING_KEEPS``); only the rest go through ``connected``.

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
# from north, as docs/explanation/model.md, "The world".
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



def _ring_keeps() -> np.ndarray:
    """RING_KEEPS[m]: the face neighbours in ring mask m are joined within the ring.

    Bit k-1 of m is set when the cell in direction k (1..8, clockwise from N)
    holds a module; consecutive ring cells share a face, so the set cells fall
    into runs around the ring. When every face neighbour (bits 0, 2, 4, 6)
    lies in one run, the others stay connected without the mover: any path
    through the mover can go round the ring instead.
    """
    keeps = np.zeros(256, dtype=np.bool_)
    for m in range(256):
        runs = [[]]
        for b in range(8):
            if m >> b & 1:
                runs[-1].append(b)
            elif runs[-1]:
                runs.append([])
        if len(runs) > 1 and m & 1 and m >> 7 & 1:  # a run across NW-N closes the ring
            runs[0] += runs.pop()
        faces = {b for b in (0, 2, 4, 6) if m >> b & 1}
        keeps[m] = sum(1 for r in runs if faces & set(r)) <= 1
    return keeps


RING_KEEPS = _ring_keeps()


@njit(leaf=True)
def _occupied(grid, x, y):
    return grid[x, y] != FREE


@njit(leaf=True)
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


@njit(leaf=True)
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
    return joined(grid, positions, np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.int64))


@njit(leaf=True)
def joined(grid, positions, seen, stack):
    """connected, with scratch arrays of N entries (seen, stack) from the caller."""
    n = positions.shape[0]
    if n <= 1:
        return True
    for j in range(n):
        seen[j] = False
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


@njit(leaf=True)
def _ring(grid, x, y):
    """The ring mask at (x, y): bit k-1 set iff the cell in direction k holds a module."""
    m = 0
    for k in range(1, 9):
        if grid[x + DX[k], y + DY[k]] > 0:
            m |= 1 << (k - 1)
    return m


@njit(leaf=True)
def _touches_module(grid, x, y):
    """Whether a module sits on a face of cell (x, y)."""
    for k in (N, E, S, W):
        if grid[x + DX[k], y + DY[k]] > 0:
            return True
    return False


@njit(leaf=True)
def _move(grid, positions, i, x, y, tx, ty):
    grid[x, y] = FREE
    grid[tx, ty] = i + 1
    positions[i, 0] = tx
    positions[i, 1] = ty


@njit(leaf=True)
def _try_move(grid, positions, i, a, keep, seen, stack):
    """Whether the (non-NOP) action a of module i is legal; with keep, a legal move stays applied."""
    x = positions[i, 0]
    y = positions[i, 1]
    if not _locally_legal(grid, x, y, a):
        return False
    return _connected_move(grid, positions, i, a, _ring(grid, x, y), keep, seen, stack)


@njit(leaf=True)
def _connected_move(grid, positions, i, a, ring, keep, seen, stack):
    """The connectivity half of _try_move for a locally legal action; ring is the mover's ring mask."""
    x = positions[i, 0]
    y = positions[i, 1]
    tx = x + DX[a]
    ty = y + DY[a]
    _move(grid, positions, i, x, y, tx, ty)
    # The others stay joined and the mover lands on one of them: connected
    # for certain; otherwise search.
    ok = (RING_KEEPS[ring] and _touches_module(grid, tx, ty)) or joined(grid, positions, seen, stack)
    if not (ok and keep):
        _move(grid, positions, i, tx, ty, x, y)
    return ok


@njit(leaf=True)
def apply_observed(grid, positions, i, a, o, seen, stack):
    """apply_move for a module whose observation of the present state is o (seen, stack: joined's scratch).

    The face/corner rule reads only occupied cells around the module, which
    is what o holds (``LOCALLY_LEGAL``); o's modules are its occupied cells
    but for the ground row (bits SE, S, SW when the cell below is ground).
    """
    if a == NOP or not LOCALLY_LEGAL[o, a]:
        return False
    ring = o
    if grid[positions[i, 0], positions[i, 1] - 1] == GROUND:
        ring &= ~GROUND_BITS
    return _connected_move(grid, positions, i, a, ring, True, seen, stack)


@njit
def is_legal(grid, positions, i, a):
    """Whether module i may take action a now (NOP is always legal)."""
    n = positions.shape[0]
    return a == NOP or _try_move(grid, positions, i, a, False, np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.int64))


@njit
def apply_move(grid, positions, i, a):
    """Apply action a of module i if legal; return True when the module moved."""
    n = positions.shape[0]
    return apply_move_with(grid, positions, i, a, np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.int64))


@njit(leaf=True)
def apply_move_with(grid, positions, i, a, seen, stack):
    """apply_move with joined's scratch arrays (seen, stack) from the caller."""
    return a != NOP and _try_move(grid, positions, i, a, True, seen, stack)


@njit(leaf=True)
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


def _locally_legal_table() -> np.ndarray:
    """LOCALLY_LEGAL[o, a]: _locally_legal for a module whose 8 neighbours are occupied as in observation o."""
    table = np.zeros((N_OBSERVATIONS, N_ACTIONS), dtype=np.bool_)
    for o in range(N_OBSERVATIONS):
        grid = np.zeros((5, 5), dtype=np.int32)
        for k in range(1, 9):
            if o >> (k - 1) & 1:
                grid[2 + DX[k], 2 + DY[k]] = 1
        for a in range(N_ACTIONS):
            table[o, a] = _locally_legal(grid, 2, 2, a)
    return table


LOCALLY_LEGAL = _locally_legal_table()
GROUND_BITS = (1 << (SE - 1)) | (1 << (S - 1)) | (1 << (SW - 1))
"""Observation bits of the three cells below a module."""
