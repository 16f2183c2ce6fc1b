"""The sliding-square rules, by hand-drawn cases and by hypothesis properties.

The properties check the compiled rules against a direct reading of docs/explanation/model.md
section 1 written here in plain Python (``reference_legal``).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.physics import rules
from coordinator.physics.lattice import Lattice, initial_cells

D = {name: (int(rules.DX[k]), int(rules.DY[k])) for k, name in enumerate(rules.ACTION_NAMES)}
STRAIGHT = {"N": ("E", "W"), "E": ("N", "S"), "S": ("E", "W"), "W": ("N", "S")}
DIAGONAL = {"NE": ("N", "E"), "SE": ("S", "E"), "SW": ("S", "W"), "NW": ("N", "W")}


def add(*vs):
    return tuple(sum(c) for c in zip(*vs))


# -- hand-drawn cases --------------------------------------------------------


@pytest.mark.parametrize("d", STRAIGHT)
@pytest.mark.parametrize("side", [0, 1])
def test_straight_move_slides_along_either_face(d, side):
    s = STRAIGHT[d][side]
    cells = [(0, 0), D[s], add(D[s], D[d])]
    lat = Lattice(cells, ground=False)
    a = rules.ACTION_NAMES.index(d)
    assert lat.is_legal(0, a)
    assert lat.apply(0, a)
    assert tuple(lat.positions[0]) == D[d]


@pytest.mark.parametrize("d", STRAIGHT)
@pytest.mark.parametrize("side", [0, 1])
def test_straight_move_needs_both_cells_of_the_face(d, side):
    s = STRAIGHT[d][side]
    lat = Lattice([(0, 0), D[s]], ground=False)
    a = rules.ACTION_NAMES.index(d)
    assert not lat.is_legal(0, a)
    assert not lat.apply(0, a)
    assert tuple(lat.positions[0]) == (0, 0)


@pytest.mark.parametrize("d", DIAGONAL)
@pytest.mark.parametrize("pivot", [0, 1])
def test_diagonal_move_turns_around_either_pivot(d, pivot):
    p = D[DIAGONAL[d][pivot]]
    lat = Lattice([(0, 0), p], ground=False)
    a = rules.ACTION_NAMES.index(d)
    assert lat.is_legal(0, a)
    assert lat.apply(0, a)
    assert tuple(lat.positions[0]) == D[d]


@pytest.mark.parametrize("d", DIAGONAL)
def test_diagonal_move_is_not_convex_with_both_components_occupied(d):
    u, v = (D[c] for c in DIAGONAL[d])
    lat = Lattice([(0, 0), u, v], ground=False)
    assert not lat.is_legal(0, rules.ACTION_NAMES.index(d))


def test_diagonal_move_needs_a_pivot():
    # A module alone (no ground) has nothing to turn around.
    lat = Lattice([(0, 0)], ground=False)
    for d in DIAGONAL:
        assert not lat.is_legal(0, rules.ACTION_NAMES.index(d))


def test_move_that_would_disconnect_is_illegal():
    # Two modules side by side on the ground: sliding west is locally fine
    # (ground below both cells) but leaves the pair apart.
    lat = Lattice([(0, 0), (1, 0)])
    assert not lat.is_legal(0, rules.W)
    assert not lat.apply(0, rules.W)
    assert lat.positions.tolist() == [[0, 0], [1, 0]]


def test_sliding_on_the_ground():
    lone = Lattice([(0, 0)])
    assert lone.apply(0, rules.E)
    assert lone.positions.tolist() == [[1, 0]]
    # With a module above, the bottom one slides east under the overhang.
    lat = Lattice([(0, 0), (0, 1), (1, 1)])
    assert lat.apply(0, rules.E)
    assert lat.positions.tolist() == [[1, 0], [0, 1], [1, 1]]


def test_ground_blocks_and_serves_as_pivot():
    lone = Lattice([(0, 0)])
    assert not lone.is_legal(0, rules.S)
    assert not lone.is_legal(0, rules.SE)  # the target cell is ground
    # A module on top of another turns down around the lower one's corner.
    lat = Lattice([(0, 0), (0, 1)])
    assert lat.apply(1, rules.SE)
    assert lat.positions.tolist() == [[0, 0], [1, 0]]


def test_occupied_target_is_illegal():
    lat = Lattice([(0, 0), (1, 0)])
    assert not lat.is_legal(0, rules.E)
    assert not lat.apply(1, rules.W)


def test_nop_is_always_legal_and_never_moves():
    lat = Lattice([(0, 0), (1, 0)])
    assert lat.is_legal(0, rules.NOP)
    assert not lat.apply(0, rules.NOP)


def test_observation_bits():
    # Module 0 at (1, 0) on the ground: SE, S, SW are ground (bits 3, 4, 5);
    # module 1 at (2, 0) is east (bit 2), module 2 at (1, 1) north (bit 0).
    lat = Lattice([(1, 0), (2, 0), (1, 1)])
    assert lat.observe(0) == (1 << 0) | (1 << 2) | (1 << 3) | (1 << 4) | (1 << 5)
    assert lat.neighbours(0) == [2, 1]
    assert Lattice([(0, 0)], ground=False).observe(0) == 0


def test_initial_rectangle_is_filled_row_by_row():
    assert initial_cells(5, 2) == [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2)]


@pytest.mark.parametrize(
    "cells, ground, message",
    [
        ([(0, 0), (0, 0)], True, "share a cell"),
        ([(0, 0), (2, 0)], True, "not face-connected"),
        ([(0, 0), (1, 1)], True, "not face-connected"),
        ([(0, -1)], True, "below ground"),
        ([], True, "at least one module"),
    ],
)
def test_bad_robots_are_value_errors(cells, ground, message):
    with pytest.raises(ValueError, match=message):
        Lattice(cells, ground=ground)


def test_far_travel_grows_the_grid():
    lat = Lattice([(0, 0)])
    for _ in range(40):
        assert lat.apply(0, rules.E)
    assert lat.positions.tolist() == [[40, 0]]
    assert lat.observe(0) == 0b111000


# -- properties against a plain reading of docs/explanation/model.md ---------------------


def occupied(cells: set, ground: bool, c) -> bool:
    return c in cells or (ground and c[1] < 0)


def face_connected(cells: set) -> bool:
    start = next(iter(cells))
    seen, todo = {start}, [start]
    while todo:
        x, y = todo.pop()
        for d in ("N", "E", "S", "W"):
            c = add((x, y), D[d])
            if c in cells and c not in seen:
                seen.add(c)
                todo.append(c)
    return len(seen) == len(cells)


def reference_legal(positions, ground: bool, i: int, a: int) -> bool:
    name = rules.ACTION_NAMES[a]
    if name == "NOP":
        return True
    cells = {tuple(p) for p in positions}
    p = tuple(positions[i])
    target = add(p, D[name])
    if occupied(cells, ground, target):
        return False
    if name in STRAIGHT:
        ok = any(
            occupied(cells, ground, add(p, D[s])) and occupied(cells, ground, add(p, D[s], D[name]))
            for s in STRAIGHT[name]
        )
    else:
        u, v = (occupied(cells, ground, add(p, D[c])) for c in DIAGONAL[name])
        ok = u != v
    return ok and face_connected((cells - {p}) | {target})


def reference_observation(positions, ground: bool, i: int) -> int:
    cells = {tuple(p) for p in positions}
    p = tuple(positions[i])
    return sum(1 << (k - 1) for k in range(1, 9) if occupied(cells, ground, add(p, D[rules.ACTION_NAMES[k]])))


@settings(max_examples=60, deadline=None)
@given(
    modules=st.integers(1, 10),
    width=st.integers(1, 4),
    ground=st.booleans(),
    moves=st.lists(st.tuples(st.integers(0, 9), st.integers(0, 8)), min_size=1, max_size=120),
)
def test_random_rollouts_keep_the_invariants(modules, width, ground, moves):
    lat = Lattice(initial_cells(modules, min(width, modules)), ground=ground)
    for i, a in moves:
        i %= modules
        before = lat.positions
        expected = reference_legal(before, ground, i, a)
        assert lat.is_legal(i, a) == expected
        moved = lat.apply(i, a)
        assert moved == (expected and a != rules.NOP)
        after = lat.positions
        cells = {tuple(p) for p in after}
        assert len(cells) == modules
        assert face_connected(cells)
        if ground:
            assert (after[:, 1] >= 0).all()
        for j in range(modules):
            assert lat.observe(j) == reference_observation(after, ground, j)
        assert np.abs(after - before).sum() == (2 if moved and a % 2 == 0 else int(moved))


RING = [rules.ACTION_NAMES[k] for k in range(1, 9)]  # ring bit k-1 is direction k


def test_ring_keeps_exactly_when_the_face_neighbours_meet_within_the_ring():
    # Every one of the 256 rings (the centre left out): the table says the
    # face neighbours stay joined iff a search through set ring cells finds it.
    for m in range(256):
        cells = {D[RING[b]] for b in range(8) if m >> b & 1}
        faces = [D[d] for d in ("N", "E", "S", "W") if D[d] in cells]
        joined = True
        if faces:
            seen, todo = {faces[0]}, [faces[0]]
            while todo:
                p = todo.pop()
                for d in ("N", "E", "S", "W"):
                    q = add(p, D[d])
                    if q in cells and q not in seen:
                        seen.add(q)
                        todo.append(q)
            joined = all(f in seen for f in faces)
        assert rules.RING_KEEPS[m] == joined, m


@st.composite
def polyominoes(draw):
    """A face-connected set of cells grown one random face neighbour at a time, from (0, 0)."""
    cells = [(0, 0)]
    for _ in range(draw(st.integers(1, 24))):
        base = cells[draw(st.integers(0, len(cells) - 1))]
        c = add(base, D[draw(st.sampled_from(["N", "E", "S", "W"]))])
        if c not in cells and c[1] >= 0:
            cells.append(c)
    return cells


@settings(max_examples=150, deadline=None)
@given(cells=polyominoes(), ground=st.booleans())
def test_every_move_of_any_shape_is_judged_as_a_full_search_judges_it(cells, ground):
    # The local shortcuts and the race of searches against the plain definition,
    # on shapes with holes, bridges and long arms that rollouts seldom reach.
    lat = Lattice(cells, ground=ground)
    pos = lat.positions
    for i in range(len(cells)):
        for a in range(1, 9):
            legal = reference_legal(pos, ground, i, a)
            assert lat.is_legal(i, a) == legal, (cells, i, a)
            # The engine's path, from the observation, moves exactly then.
            grid, at = lat._grid.copy(), lat._pos.copy()
            scratch = np.empty(len(cells), dtype=np.bool_), np.empty(len(cells), dtype=np.int64)
            assert rules.apply_observed(grid, at, i, a, lat.observe(i), *scratch) == legal, (cells, i, a)
            assert (at[i] - lat._pos[i]).tolist() == ([int(rules.DX[a]), int(rules.DY[a])] if legal else [0, 0])
