"""The bytes an episode's exchange puts on the wire, as the fast engine counts them (docs/how-to/bandwidth.md).

Core objects: ``message_bases`` (every exchange kind's message size with
its varying fields at their smallest, from ``protocol.messages.encode``
itself), the kind indices (``REWARD_SHARE`` ... ``PARAMETER_SHARE``) and
the compiled counters, one per exchange: ``averaging_bytes`` (agree-end,
agree-rc, the reward stage of params-agree), ``step_bytes`` (agree-step),
``flood_bytes``, ``gossip_bytes``, ``central_bytes`` and
``parameter_bytes``.

What is counted: every message of the exchange, by every sender, once for
every link it crosses, as ``protocol.wire_count`` counts a zenoh run's
deliveries (a share to three neighbours is three, a broadcast one for each
module): the modules' shares, floods and pushes, their ``RoundDone``
reports, the coordinator's ``RoundTick``s, and central's uploads and the
coordinator's broadcast of the sum. That is what the modules' links carry,
however the sender batches its puts. Sizes are the ``protocol.messages``
bodies (msgpack; the sealed envelope and zenoh's framing come on top).
What a module senses for itself (its faces, its displacement: the
``Placement`` and ``EpisodeEnd`` the coordinator sends a simulated module)
and the physics of the steps are not exchange traffic and are not counted.

A message's size is its kind's base plus what its integers and its payload
add: msgpack writes an int in 1, 2, 3, 5 or 9 bytes by its value
(``int_extra``) and a bin field with a 2, 3 or 5 byte header
(``bin_size``). Payloads are counted without being built: rle and sparse
counters by ``protocol.experience_kernels.counts_length``, histories by
``history_length``, parameters by ``protocol.parameters.length``. Averaged
counters are averaged as tables here, on the cells the episode touched, for
as long as their size can change: a module's table stops changing size once
every module of its piece of the robot has reached it (no cell can join)
and its counts need float64 (averaged values never become short integers
again). ``tests/test_wire_bytes.py`` holds every count to the in-memory
cores' and stack's, byte for byte.
"""

import numpy as np
from protocol.jit import njit

from coordinator.engine import exchange_math as xm
from module_node.agreement_math import REPORT_EVERY
from module_node.exchange import END_ROUND, PARAMETER_ROUND
from protocol import experience
from protocol import messages as m
from protocol import parameters
from protocol.experience_kernels import FLOAT_MODE, N_ACTIONS, RLE, SPARSE, counts_length, history_length

REWARD_SHARE, EXPERIENCE_SHARE, ROUND_DONE, ROUND_TICK, FLOOD, GOSSIP, PARAMETER_SHARE = range(7)
"""Indices of ``message_bases``."""
EXCHANGE_KINDS = frozenset(cls.kind for cls in (m.RewardShare, m.ExperienceShare, m.RoundDone, m.RoundTick, m.Flood,
                                                 m.Gossip, m.ParameterShare))
"""The message kinds counted: the exchanges' traffic (a zenoh run's deliveries of these kinds are the same)."""


def _bin(payload: bytes) -> int:
    return len(payload) + (2 if len(payload) < 256 else 3 if len(payload) < 65536 else 5)


def message_bases() -> np.ndarray:
    """Each kind's encoded size with episode, rounds and ids 0 and no payload (its bin field subtracted)."""
    counts = experience.encode(np.ones((1, 2), dtype=np.int64), "rle")
    theta = parameters.encode(np.zeros(experience.TABLE_SHAPE))
    kinds = (
        (m.RewardShare(episode=0, round=0, sender=0, value=0.0), b""),
        (m.ExperienceShare(episode=0, round=0, sender=0, reward=0.0, experience=counts), counts),
        (m.RoundDone(episode=0, round=0, module=0, converged=False, value=0.0), b""),
        (m.RoundTick(episode=0, round=0), b""),
        (m.Flood(episode=0, sender=0, origin=0, reward=0.0, experience=counts), counts),
        (m.Gossip(episode=0, seq=0, sender=0, s_reward=0.0, weight=0.0, experience=counts), counts),
        (m.ParameterShare(episode=0, round=0, sender=0, parameters=theta), theta),
    )
    return np.array([len(m.encode(msg)) - (_bin(payload) if payload else 0) for msg, payload in kinds],
                    dtype=np.int64)


# ---------------------------------------------------------------------------
# msgpack sizes


@njit(leaf=True)
def int_extra(v):
    """Bytes msgpack spends on the int v beyond the one byte of a fixint."""
    if v >= 0:
        return 0 if v < 128 else 1 if v < 256 else 2 if v < 65536 else 4 if v < 4294967296 else 8
    return 0 if v >= -32 else 1 if v >= -128 else 2 if v >= -32768 else 4 if v >= -2147483648 else 8


@njit(leaf=True)
def bin_size(length):
    """A bin field of ``length`` bytes: its header and the bytes."""
    return length + (2 if length < 256 else 3 if length < 65536 else 5)


@njit(leaf=True)
def _ticks(base, e, r, puts):
    """``puts`` RoundTicks of round r."""
    return puts * (base[ROUND_TICK] + int_extra(e) + int_extra(r))


@njit(leaf=True)
def _reports(base, e, r, i):
    return base[ROUND_DONE] + int_extra(e) + int_extra(r) + int_extra(i)


@njit(leaf=True)
def _broadcast(live):
    """Deliveries of one message to every live module."""
    k = 0
    for i in range(live.shape[0]):
        k += live[i]
    return k


# ---------------------------------------------------------------------------
# Counter tables on the episode's cells


@njit
def episode_cells(hist_o, hist_a, live):
    """(cells, where): the cells (o * 9 + a, ascending) any live module counted, and cell -> its index or -1."""
    where = np.full(experience.TABLE_SHAPE[0] * N_ACTIONS, -1, dtype=np.int64)
    n, steps = hist_o.shape
    for i in range(n):
        if live[i]:
            for t in range(steps):
                where[hist_o[i, t] * N_ACTIONS + hist_a[i, t]] = 0
    cells = np.flatnonzero(where >= 0)
    for k in range(cells.shape[0]):
        where[cells[k]] = k
    return cells, where


@njit
def own_tables(hist_o, hist_a, live, where, size):
    """Every module's counters of the episode on the episode's cells (N x size)."""
    n, steps = hist_o.shape
    tables = np.zeros((n, size))
    for i in range(n):
        if live[i]:
            for t in range(steps):
                tables[i, where[hist_o[i, t] * N_ACTIONS + hist_a[i, t]]] += 1.0
    return tables


@njit(leaf=True)
def table_length(cells, row, scheme, idx, vals):
    """(length, mode) of one table's payload (``row`` on ``cells``; idx/vals: scratch of cells' size)."""
    k = 0
    for c in range(cells.shape[0]):
        if row[c] != 0.0:
            idx[k] = cells[c]
            vals[k] = row[c]
            k += 1
    return counts_length(idx[:k], vals[:k], scheme)


# ---------------------------------------------------------------------------
# The exchanges


@njit
def _component_sizes(nbr, deg, live):
    """Live modules in each live module's face-connected piece."""
    n = live.shape[0]
    comp = np.full(n, -1, dtype=np.int64)
    size = np.zeros(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    for s in range(n):
        if not live[s] or comp[s] >= 0:
            continue
        comp[s] = s
        stack[0] = s
        top, count = 1, 0
        while top:
            top -= 1
            i = stack[top]
            count += 1
            for f in range(deg[i]):
                j = nbr[i, f]
                if comp[j] < 0:
                    comp[j] = s
                    stack[top] = j
                    top += 1
        size[s] = count
    out = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if live[i]:
            out[i] = size[comp[i]]
    return out


@njit
def averaging_bytes(base, e, x0, nbr, deg, partner, live, pairwise, tolerance, cap, rounds, hist_o, hist_a,
                    counters):
    """Bytes of a converge-mode averaging exchange that ran ``rounds`` rounds from the rewards x0.

    The rounds are replayed as ``exchange_math.average`` runs them (the
    convergence of each module in each round decides the reports and the
    ticks); with ``counters`` (agree-rc) the shares carry the modules'
    averaged counters, rle.
    """
    n = live.shape[0]
    need = xm.PAIRWISE_STREAK if pairwise else 1
    v = xm.padded(x0)
    new_v = np.empty(n + 1)
    streak = np.zeros(n, dtype=np.int64)
    xe = int_extra(e)
    total = _ticks(base, e, 0, _broadcast(live))
    share = base[EXPERIENCE_SHARE if counters else REWARD_SHARE] + xe
    cells, where = episode_cells(hist_o, hist_a, live)
    if not counters:
        cells = cells[:0]
    size = cells.shape[0]
    tables = own_tables(hist_o, hist_a, live, where, size) if counters else np.zeros((n, 0))
    spare = np.empty((n, size))
    idx = np.empty(size, dtype=np.int64)
    vals = np.empty(size)
    length = np.zeros(n, dtype=np.int64)
    frozen = np.zeros(n, dtype=np.bool_)
    reach = np.eye(n, dtype=np.bool_)
    reached = np.ones(n, dtype=np.int64)
    whole = _component_sizes(nbr, deg, live)
    settled = not counters
    for r in range(rounds):
        rx = int_extra(r)
        if not settled:
            for i in range(n):
                if live[i] and not frozen[i]:
                    length[i], mode = table_length(cells, tables[i], RLE, idx, vals)
                    frozen[i] = mode == FLOAT_MODE and reached[i] == whole[i]
        for i in range(n):
            if not live[i]:
                continue
            partners = (1 if partner[r & 3, i] >= 0 else 0) if pairwise else deg[i]
            total += partners * (share + rx + int_extra(i) + (bin_size(length[i]) if counters else 0))
        xm.mix_round(v, nbr, deg, partner, live, pairwise, r, new_v)
        converged = 0
        for i in range(n):
            if not live[i]:
                continue
            streak[i] = streak[i] + 1 if abs(new_v[i] - v[i]) < tolerance else 0
            done = streak[i] >= need
            converged += done
            if done or (r + 1) % REPORT_EVERY == 0 or r + 1 >= cap:
                total += _reports(base, e, r, i)
        if r + 1 < rounds:  # the clock ticks the next round to the modules that converged in this one
            total += _ticks(base, e, r + 1, converged)
        v, new_v = new_v, v
        if not settled:
            settled = _mix_tables(tables, spare, reach, reached, nbr, deg, partner, live, pairwise, r, frozen)
    return total + _ticks(base, e, END_ROUND, _broadcast(live))


@njit
def _mix_tables(tables, spare, reach, reached, nbr, deg, partner, live, pairwise, r, frozen):
    """Round r on the counter tables, as the cores average them (and who has reached whom); True: all frozen."""
    n = live.shape[0]
    for i in range(n):
        spare[i] = tables[i]
        if not live[i]:
            continue
        if pairwise:
            j = partner[r & 3, i]
            if j >= 0:
                spare[i] = (tables[i] + tables[j]) / 2.0
        elif deg[i]:
            acc = tables[i].copy()
            for f in range(deg[i]):
                acc += tables[nbr[i, f]]
            spare[i] = acc / (1.0 + deg[i])
    tables[:, :] = spare
    new_reach = reach.copy()
    for i in range(n):
        if not live[i]:
            continue
        if pairwise:
            j = partner[r & 3, i]
            if j >= 0:
                new_reach[i] |= reach[j]
        else:
            for f in range(deg[i]):
                new_reach[i] |= reach[nbr[i, f]]
    reach[:, :] = new_reach
    settled = True
    for i in range(n):
        reached[i] = reach[i].sum()
        settled &= frozen[i] or not live[i]
    return settled


@njit(leaf=True)
def step_bytes(base, e, first, k, nbr, deg, partner, live, pairwise):
    """Bytes of agree-step's k rounds first .. first + k - 1 after one step: the first ticked, every one reported."""
    xe = int_extra(e)
    total = _ticks(base, e, first, _broadcast(live))
    for r in range(first, first + k):
        rx = int_extra(r)
        for i in range(live.shape[0]):
            if live[i]:
                partners = (1 if partner[r & 3, i] >= 0 else 0) if pairwise else deg[i]
                total += partners * (base[REWARD_SHARE] + xe + rx + int_extra(i)) + _reports(base, e, r, i)
    return total


@njit
def flood_bytes(base, e, dist, deg, live, rounds, ended_quiet, hist_o, hist_a):
    """Bytes of a flood that used ``rounds`` rounds (``ended_quiet``: by the quiet rounds, else max_rounds).

    Module i forwards origin j's entry at tick dist(i, j) to every neighbour
    but the one it came from (its own, at tick 0, to all); the clock ticks
    rounds 0 .. rounds (0 .. rounds - 1 when max_rounds ended it), every module
    reporting the previous round at each tick after the first.
    """
    n = live.shape[0]
    xe = int_extra(e)
    ticks = rounds + 1 if ended_quiet else rounds
    cells, where = episode_cells(hist_o, hist_a, live)
    tables = own_tables(hist_o, hist_a, live, where, cells.shape[0])
    idx = np.empty(cells.shape[0], dtype=np.int64)
    vals = np.empty(cells.shape[0])
    length = np.zeros(n, dtype=np.int64)
    for j in range(n):
        if live[j]:
            length[j] = table_length(cells, tables[j], RLE, idx, vals)[0]
    total = 0
    for t in range(ticks):
        total += _ticks(base, e, t, _broadcast(live))
        for i in range(n):
            if live[i] and t > 0:
                total += _reports(base, e, t - 1, i)
    for i in range(n):
        if not live[i]:
            continue
        for j in range(n):
            d = dist[i, j]
            if d < 0 or d >= ticks:
                continue
            out = deg[i] if d == 0 else deg[i] - 1
            total += out * (base[FLOOD] + xe + int_extra(i) + int_extra(j) + bin_size(length[j]))
    return total + _ticks(base, e, END_ROUND, _broadcast(live))


@njit
def gossip_bytes(base, e, nbr, deg, live, u, hist_o, hist_a):
    """Bytes of push-sum gossip with this episode's draws u (N x 2 x G), the pushes replayed on the tables.

    Each push carries the pushed half of the sender's counter sums, rle;
    every module reports once, then the end tick.
    """
    n = live.shape[0]
    g = u.shape[2]
    xe = int_extra(e)
    cells, where = episode_cells(hist_o, hist_a, live)
    size = cells.shape[0]
    tables = own_tables(hist_o, hist_a, live, where, size)
    idx = np.empty(size, dtype=np.int64)
    vals = np.empty(size)
    order = xm.activation_order(u)
    reach = np.eye(n, dtype=np.bool_)
    whole = _component_sizes(nbr, deg, live)
    frozen = np.zeros(n, dtype=np.bool_)
    length = np.zeros(n, dtype=np.int64)
    total = 0
    for a in order:
        i, k = a // g, a % g
        if not live[i] or deg[i] == 0:
            continue
        j = nbr[i, int(u[i, 1, k] * deg[i])]
        if not frozen[i]:
            tables[i] *= 0.5
            length[i], mode = table_length(cells, tables[i], RLE, idx, vals)
            frozen[i] = mode == FLOAT_MODE and reach[i].sum() == whole[i] and frozen_receivers(frozen, nbr, deg, i)
            tables[j] += tables[i]
            reach[j] |= reach[i]
        total += base[GOSSIP] + xe + int_extra(k) + int_extra(i) + bin_size(length[i])
    for i in range(n):
        if live[i]:
            total += _reports(base, e, g, i)
    return total + _ticks(base, e, END_ROUND, _broadcast(live))


@njit(leaf=True)
def frozen_receivers(frozen, nbr, deg, i):
    """Module i's table may stop changing only once none of its neighbours needs its pushes' exact values."""
    for f in range(deg[i]):
        if not frozen[nbr[i, f]]:
            return False
    return True


@njit
def central_bytes(base, e, steps, live, hist_o, hist_a):
    """Bytes of central: every live module uploads its history, the coordinator sends each the summed counters."""
    n = live.shape[0]
    xe = int_extra(e)
    cells, where = episode_cells(hist_o, hist_a, live)
    tables = own_tables(hist_o, hist_a, live, where, cells.shape[0])
    total_table = np.zeros((1, cells.shape[0]))
    for i in range(n):
        if live[i]:
            total_table[0] += tables[i]
    idx = np.empty(cells.shape[0], dtype=np.int64)
    vals = np.empty(cells.shape[0])
    total = 0
    for i in range(n):
        if live[i]:
            total += base[EXPERIENCE_SHARE] + xe + int_extra(i) + bin_size(history_length(steps))
    length = table_length(cells, total_table[0], SPARSE, idx, vals)[0]
    return total + _broadcast(live) * (base[EXPERIENCE_SHARE] + xe + bin_size(length))


@njit(leaf=True)
def parameter_bytes(base, e, rows, deg, live):
    """Bytes of the parameter rounds: ``rows[r, i]`` rows in module i's share of round r to each neighbour,
    every module reporting every round, the first round ticked (rounds numbered from ``PARAMETER_ROUND``)."""
    xe = int_extra(e)
    total = _ticks(base, e, PARAMETER_ROUND, _broadcast(live))
    for r in range(rows.shape[0]):
        rx = int_extra(PARAMETER_ROUND + r)
        for i in range(live.shape[0]):
            if live[i]:
                size = base[PARAMETER_SHARE] + xe + rx + int_extra(i) + bin_size(parameters.length(rows[r, i]))
                total += deg[i] * size + _reports(base, e, PARAMETER_ROUND + r, i)
    return total


@njit
def episode_bytes(cond, base, e, grid, pos, origin, live, rewards, params, rounds, hist_o, hist_a, u_gossip):
    """The bytes of episode e's exchange at its end under condition ``cond`` (agree-step's are counted after
    every step, ``step_bytes``; parameter rounds by ``parameter_bytes``)."""
    if cond == xm.CENTRAL:
        return central_bytes(base, e, hist_o.shape[1], live, hist_o, hist_a)
    if cond != xm.AGREE_END and cond != xm.AGREE_RC and cond != xm.PARAMS_AGREE and cond != xm.FLOOD_ID \
            and cond != xm.GOSSIP:
        return 0
    n = live.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    xm.live_faces(grid, pos, live, faces)
    nbr, deg, partner = xm.neighbourhood(faces, live, pos, origin)
    if cond == xm.FLOOD_ID:
        dist, diameter = xm.distances(faces, live)
        quiet = diameter + int(params[xm.P_FLOOD_TIMEOUT]) < int(params[xm.P_MAX_ROUNDS])
        return flood_bytes(base, e, dist, deg, live, rounds, quiet, hist_o, hist_a)
    if cond == xm.GOSSIP:
        return gossip_bytes(base, e, nbr, deg, live, u_gossip, hist_o, hist_a)
    return averaging_bytes(base, e, rewards, nbr, deg, partner, live, params[xm.P_PAIRWISE] != 0.0,
                           params[xm.P_TOLERANCE], int(params[xm.P_ROUND_LIMIT]), rounds, hist_o, hist_a,
                           cond == xm.AGREE_RC)
