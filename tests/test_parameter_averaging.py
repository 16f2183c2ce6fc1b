"""Parameter averaging (``module_node.parameter_averaging``) over the in-memory bus, messages on the full wire form.

The cores' k rounds give the engine's ``average_parameters`` bit for bit on
any configuration and any delivery order; a core refuses what does not fit
(and counts it); a tick of a later round closes a round whose share never
came; and the conditions that keep their theta get no core.
"""

import numpy as np
import pytest

from coordinator.core.exchange_clock import parameter_clock_for
from coordinator.engine import exchange_math as xm
from coordinator.engine.local import grid_origin, initial_state
from coordinator.physics.lattice import Lattice
from coordinator.simulation.memory_bus import BUS_TIMING, Bus, faces
from module_node.exchange import PARAMETER_ROUND
from module_node.parameter_averaging import ParameterCore, make_parameter_core
from protocol import messages as m
from protocol import parameters
from protocol.messages import COORDINATOR_ID
from scenarios.conditions import CONDITIONS
from scenarios.loader import Agreement

L_SHAPE = [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (0, 2), (0, 3)]
BLOCK = [(x, y) for y in range(5) for x in range(3)]


def thetas(rng, n):
    theta = np.zeros((n, 256, 9))
    for i in range(n):
        rows = rng.choice(256, 6, replace=False)
        theta[i, rows] = rng.normal(size=(6, 9))
    return theta


def engine_average(cells, theta, k):
    lat = Lattice(cells)
    steps = 12
    grid, _ = initial_state(lat.n, 3, steps)
    grid[grid > 0] = 0
    pos = lat.positions + grid_origin(steps)
    grid[pos[:, 0], pos[:, 1]] = np.arange(1, lat.n + 1, dtype=np.int32)
    out = theta.copy()
    n = lat.n
    xm.average_parameters(grid, pos, np.ones(n, dtype=np.bool_), out, k, (out != 0).any(axis=(0, 2)),
                          np.zeros((n, 256), dtype=np.bool_), np.zeros((k, n), dtype=np.int64),
                          np.zeros((k, n), dtype=np.int64), np.zeros_like(out))
    return out


def bus_average(cells, theta, k, seed, episode=0):
    lat = Lattice(cells)
    ag = Agreement(parameter_rounds=k)
    cores = {i: ParameterCore(i, ag) for i in range(lat.n)}
    clock = parameter_clock_for("params", ag, BUS_TIMING)
    bus = Bus(seed=seed, wire=True)
    f = faces(lat)
    for i in range(lat.n):
        bus.send(i, cores[i].start(episode, 1.0, theta[i], f[i], lat.positions[i], bus.now))
    bus.send(COORDINATOR_ID, clock.start(episode, range(lat.n), bus.now, PARAMETER_ROUND))
    bus.run(cores, clock)
    assert clock.done and clock.rounds == k
    assert all(c.done and c.rounds == k and not c.rejected for c in cores.values())
    return np.stack([cores[i].result()[1] for i in range(lat.n)])


@pytest.mark.parametrize("cells", [L_SHAPE, BLOCK])
@pytest.mark.parametrize("k", [1, 3])
def test_the_cores_average_theta_as_the_engine_does_in_any_order(cells, k):
    theta = thetas(np.random.default_rng(k), len(cells))
    want = engine_average(cells, theta, k)
    for seed in (1, 2):
        got = bus_average(cells, theta, k, seed)
        assert (got.view(np.int64) == want.view(np.int64)).all()
    assert not np.array_equal(want, theta)


def share(episode, j, sender, theta):
    return m.ParameterShare(episode=episode, round=PARAMETER_ROUND + j, sender=sender,
                            parameters=parameters.encode(theta))


def started(k=2, faces=(1, 2, None, None)):
    core = ParameterCore(0, Agreement(parameter_rounds=k))
    out = core.start(0, 0.5, np.ones((256, 9)), faces, (0, 0), 0.0)
    return core, out


def test_a_core_sends_its_theta_to_every_neighbour_and_refuses_what_does_not_fit():
    core, out = started(k=4)
    assert sorted(to for to, _ in out) == [1, 2]
    assert (parameters.decode(out[0][1].parameters) == 1.0).all()
    t = np.full((256, 9), 3.0)
    assert core.handle(share(0, 0, 3, t), 0.0) == []  # not a neighbour
    assert core.handle(share(0, 0, 1, t), 0.0) == []
    assert core.handle(share(0, 0, 1, t), 0.0) == []  # duplicate
    assert core.handle(share(0, 2, 2, t), 0.0) == []  # round ahead
    assert core.handle(share(0, 4, 2, t), 0.0) == []  # not one of the k rounds
    assert core.handle(m.ParameterShare(episode=0, round=3, sender=2, parameters=parameters.encode(t)), 0.0) == []
    bad = m.ParameterShare(episode=0, round=PARAMETER_ROUND, sender=2, parameters=b"\x31\x05")  # built, not decoded
    assert core.handle(bad, 0.0) == []
    assert core.rejected == {"not a neighbour": 1, "duplicate": 1, "round ahead of the clock": 1,
                             "not a parameter round": 2, "bad parameters": 1}
    out = core.handle(share(0, 0, 2, t), 0.0)
    done = [msg for to, msg in out if to == COORDINATOR_ID]
    assert done == [m.RoundDone(episode=0, round=PARAMETER_ROUND, module=0, converged=True, value=0.5)]
    assert (core._theta == 7.0 / 3).all() and not core.done  # (1 + 3 + 3) / 3, and round 1 is open
    for j in (1, 2, 3):
        core.handle(share(0, j, 1, t), 0.0)
        core.handle(share(0, j, 2, t), 0.0)
    assert core.done and core.rounds == 4
    assert core.tick(m.RoundTick(episode=0, round=PARAMETER_ROUND), 0.0) == [] and core.rejected.total() == 6


def test_a_tick_of_a_later_round_closes_the_open_one_with_what_came():
    core, _ = started(k=3)
    core.handle(share(0, 0, 1, np.full((256, 9), 4.0)), 0.0)  # module 2's share of round 0 never comes
    out = core.tick(m.RoundTick(episode=0, round=PARAMETER_ROUND + 1), 0.0)
    late = [msg for to, msg in out if to == COORDINATOR_ID]
    assert late == [m.RoundDone(episode=0, round=PARAMETER_ROUND, module=0, converged=False, value=0.5)]
    assert (core._theta == 2.5).all()  # (1 + 4) / 2
    assert sorted(to for to, msg in out if to != COORDINATOR_ID) == [1, 2]  # round 1's shares


def test_a_module_without_neighbours_keeps_its_theta_and_is_done():
    core, out = started(k=2, faces=(None,) * 4)
    assert [to for to, _ in out] == [COORDINATOR_ID, COORDINATOR_ID] and core.done
    assert (core.result()[1] == 1.0).all()


@pytest.mark.parametrize("condition", CONDITIONS)
def test_only_the_parameter_conditions_get_a_core(condition):
    core = make_parameter_core(condition, 0, Agreement(parameter_rounds=2))
    assert (core is not None) == CONDITIONS[condition].averages_parameters
    assert make_parameter_core(condition, 0, Agreement(parameter_rounds=0)) is None
