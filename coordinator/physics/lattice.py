"""The 2D sliding-square lattice robot as a Python object.

Core object: ``Lattice``, a robot of N modules on an unbounded integer lattice
(optionally with solid ground at y < 0). It stores the state in the grid form
of ``coordinator.physics.rules`` and calls those compiled rules, so it computes
exactly what the fast engine computes. The grid grows when a module nears its
border; public coordinates (``positions``, constructor cells) are lattice
coordinates, independent of the grid's offset.
"""

from collections.abc import Sequence

import numpy as np

from coordinator.physics import rules

_MARGIN = 4


def initial_cells(modules: int, width: int) -> list[tuple[int, int]]:
    """The rectangle start: module i at (i mod width, i div width)."""
    return [(i % width, i // width) for i in range(modules)]


class Lattice:
    """A face-connected robot of sliding-square modules; module i at cells[i]."""

    def __init__(self, cells: Sequence[tuple[int, int]], ground: bool = True):
        pts = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("a robot needs at least one module")
        if len({(int(x), int(y)) for x, y in pts}) != len(pts):
            raise ValueError("two modules share a cell")
        if ground and (pts[:, 1] < 0).any():
            i = int(np.flatnonzero(pts[:, 1] < 0)[0])
            raise ValueError(f"module {i} at {tuple(pts[i])} is below ground (y < 0)")
        self.ground = ground
        self._place(pts)
        if not rules.connected(self._grid, self._pos):
            raise ValueError("the robot is not face-connected")
        self._scratch = np.empty(4, dtype=np.int64)

    # -- grid bookkeeping ---------------------------------------------------
    def _place(self, pts: np.ndarray) -> None:
        lo = pts.min(axis=0) - _MARGIN
        hi = pts.max(axis=0) + _MARGIN
        if self.ground:
            lo[1] = -1  # one ground row is all the rules ever look at
        self._origin = lo
        shape = tuple(int(v) for v in hi - lo + 1)
        grid = np.zeros(shape, dtype=np.int32)
        if self.ground:
            grid[:, 0] = rules.GROUND
        pos = pts - lo
        grid[pos[:, 0], pos[:, 1]] = np.arange(1, len(pts) + 1, dtype=np.int32)
        self._grid = grid
        self._pos = pos

    def _keep_border(self, i: int) -> None:
        x, y = self._pos[i]
        w, h = self._grid.shape
        if x < 2 or (y < 2 and not self.ground) or x > w - 3 or y > h - 3:
            self._place(self.positions)

    # -- public API ----------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self._pos)

    @property
    def positions(self) -> np.ndarray:
        """N x 2 int array of lattice coordinates (a copy)."""
        return self._pos + self._origin

    def _check(self, i: int, a: int | None = None) -> None:
        if not 0 <= i < self.n:
            raise ValueError(f"module id {i} outside 0..{self.n - 1}")
        if a is not None and not 0 <= a < rules.N_ACTIONS:
            raise ValueError(f"action {a} outside 0..8")

    def observe(self, i: int) -> int:
        self._check(i)
        return int(rules.observe(self._grid, self._pos, i))

    def is_legal(self, i: int, a: int) -> bool:
        self._check(i, a)
        return bool(rules.is_legal(self._grid, self._pos, i, a))

    def apply(self, i: int, a: int) -> bool:
        """Apply action a of module i; illegal means stay. True when it moved."""
        self._check(i, a)
        moved = bool(rules.apply_move(self._grid, self._pos, i, a))
        if moved:
            self._keep_border(i)
        return moved

    def neighbours(self, i: int) -> list[int]:
        """Face-neighbour ids of module i, in N, E, S, W order."""
        self._check(i)
        k = rules.face_neighbours(self._grid, self._pos, i, self._scratch)
        return [int(v) for v in self._scratch[:k]]

    def occupied(self, x: int, y: int) -> bool:
        """Whether lattice cell (x, y) holds a module or ground."""
        if self.ground and y < 0:
            return True
        gx, gy = x - self._origin[0], y - self._origin[1]
        w, h = self._grid.shape
        return 0 <= gx < w and 0 <= gy < h and self._grid[gx, gy] > 0
