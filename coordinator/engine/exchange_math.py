"""Exchanges as the fast engine computes them (docs/model.md and docs/agreement.md).

Core objects: the condition codes (``DGAPS`` ... ``CENTRAL``, each row's
``code`` in ``scenarios.conditions.CONDITIONS``), ``pack_params`` (the agreement settings as a float
vector the kernels read), the compiled ``end_of_episode``, which turns the
modules' own rewards into the reward each module learns from (``agreed``) and
the counter-mixing matrix (``mix``: module i learns from sum_j mix[i, j] C_j),
and ``step_exchange``, agree-step's k exchanges after a time step.

``end_of_episode`` returns (own_counters, rounds): whether every module uses
only its own counters (mix is then not filled) and how many exchange rounds
were used. Whether alpha is scaled is the table's (``Condition.scaled``).

Averaging is linear, so the counters of agree-rc and gossip are not averaged
table by table here: the same rounds are applied to the identity matrix (for
agree-rc as a matrix power, by repeated squaring), which gives each module's
weights over the others' counters. The message-level cores in ``module_node``
average the actual tables; both sum the rewards in the same order (own value
first, then the face neighbours in N, E, S, W order), so the agreed rewards
are bit for bit the cores' ones and the counters agree to rounding.

Faces: ``faces[i, f]`` is the live module on face f (0 N, 1 E, 2 S, 3 W) of
live module i, or -1. Pairwise matchings use lattice-coordinate parity
(``module_node.averaging.partner_face``, the one copy of the rule):
``origin`` is the grid cell of lattice (0, 0).
"""

import numpy as np
from protocol.jit import njit

from coordinator.physics import rules
from module_node.averaging import PAIRWISE_STREAK, partner_face
from scenarios.conditions import CONDITIONS

DGAPS, DGAPS_MEAN, AGREE_STEP, AGREE_END, AGREE_RC, FLOOD_ID, GOSSIP, CENTRAL = (
    CONDITIONS[name].code for name in
    ("dgaps", "dgaps-mean", "agree-step", "agree-end", "agree-rc", "flood-id", "gossip", "central"))

# Indices into the parameter vector.
P_PAIRWISE, P_TOLERANCE, P_MAX_ROUNDS, P_STEP_EXCHANGES, P_FLOOD_TIMEOUT, P_GOSSIP_ROUNDS = range(6)

_FACES = (rules.N, rules.E, rules.S, rules.W)


def pack_params(*, pairwise, tolerance, max_rounds, step_exchanges, flood_timeout, gossip_rounds) -> np.ndarray:
    p = np.zeros(6)
    p[P_PAIRWISE] = float(pairwise)
    p[P_TOLERANCE] = tolerance
    p[P_MAX_ROUNDS] = max_rounds
    p[P_STEP_EXCHANGES] = step_exchanges
    p[P_FLOOD_TIMEOUT] = flood_timeout
    p[P_GOSSIP_ROUNDS] = gossip_rounds
    return p


# ---------------------------------------------------------------------------
# Neighbourhoods


@njit
def live_faces(grid, pos, live, faces):
    """Fill faces (N x 4) with the live face neighbours of every live module (-1: none)."""
    n = pos.shape[0]
    for i in range(n):
        for f in range(4):
            faces[i, f] = -1
        if not live[i]:
            continue
        x = pos[i, 0]
        y = pos[i, 1]
        for f in range(4):
            k = _FACES[f]
            c = grid[x + rules.DX[k], y + rules.DY[k]]
            if c > 0 and live[c - 1]:
                faces[i, f] = c - 1


# ---------------------------------------------------------------------------
# One synchronous round of averaging


@njit
def mix_round(v, faces, live, pos, origin, pairwise, r, new_v):
    """new_v = v after round r: every column of v (N x K) averaged the same way."""
    n, width = v.shape
    for i in range(n):
        if not live[i]:
            new_v[i, :] = v[i, :]
            continue
        if pairwise:
            f = partner_face(r, (pos[i, 0] - origin[0]) & 1, (pos[i, 1] - origin[1]) & 1)
            j = faces[i, f]
            if j < 0:
                new_v[i, :] = v[i, :]
            else:
                for k in range(width):
                    new_v[i, k] = (v[i, k] + v[j, k]) / 2.0
            continue
        c = 0
        for f in range(4):
            if faces[i, f] >= 0:
                c += 1
        for k in range(width):
            t = v[i, k]
            for f in range(4):
                j = faces[i, f]
                if j >= 0:
                    t += v[j, k]
            new_v[i, k] = t / (1.0 + c)


@njit
def average(grid, pos, origin, live, pairwise, tolerance, max_rounds, x, with_m, m):
    """Average x in place to convergence (docs/agreement.md); m = mixing matrix if with_m. Returns rounds."""
    n = x.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    need = PAIRWISE_STREAK if pairwise else 1
    streak = np.zeros(n, dtype=np.int64)
    v = np.empty((n, 1))
    v[:, 0] = x
    new_v = np.empty_like(v)
    rounds = 0
    while rounds < max_rounds:
        mix_round(v, faces, live, pos, origin, pairwise, rounds, new_v)
        done = True
        for i in range(n):
            if not live[i]:
                continue
            if abs(new_v[i, 0] - v[i, 0]) < tolerance:
                streak[i] += 1
            else:
                streak[i] = 0
            if streak[i] < need:
                done = False
        v, new_v = new_v, v
        rounds += 1
        if done:
            break
    x[:] = v[:, 0]
    if with_m:
        mixing_matrix(faces, live, pos, origin, pairwise, rounds, m)
    return rounds


@njit
def _round_matrix(faces, live, pos, origin, pairwise, r):
    """W with x(after round r) = W x(before): one round as a matrix."""
    n = faces.shape[0]
    w = np.eye(n)
    probe = np.empty((n, n))
    mix_round(w, faces, live, pos, origin, pairwise, r, probe)
    return probe


@njit
def mixing_matrix(faces, live, pos, origin, pairwise, rounds, m):
    """m = the product of rounds 0 .. rounds-1 as a matrix, by repeated squaring.

    Averaging is linear, so this is what the rounds do to the identity matrix
    (to rounding: about 1e-15, not bit for bit) at a fraction of the cost.
    Pairwise rounds repeat with period 4: m = W_{q-1}..W_0 (W_3 W_2 W_1 W_0)^c.
    """
    if pairwise:
        base = _round_matrix(faces, live, pos, origin, pairwise, 0)
        for r in range(1, 4):
            base = _round_matrix(faces, live, pos, origin, pairwise, r) @ base
        cycles, rest = rounds // 4, rounds % 4
    else:
        base = _round_matrix(faces, live, pos, origin, pairwise, 0)
        cycles, rest = rounds, 0
    acc = np.eye(faces.shape[0])
    while cycles:
        if cycles & 1:
            acc = acc @ base
        cycles >>= 1
        if cycles:
            base = base @ base
    for r in range(rest):
        acc = _round_matrix(faces, live, pos, origin, pairwise, r) @ acc
    m[:, :] = acc


@njit
def step_exchange(grid, pos, origin, live, pairwise, first_round, k, x, faces, new_x):
    """agree-step: rounds first_round .. first_round + k - 1 on the configuration now.

    x and new_x are N x 1 (new_x and faces are scratch).
    """
    live_faces(grid, pos, live, faces)
    for j in range(k):
        mix_round(x, faces, live, pos, origin, pairwise, first_round + j, new_x)
        x[:, :] = new_x


# ---------------------------------------------------------------------------
# Algorithm 3: flooding by id


@njit
def flood(grid, pos, live, timeout, max_rounds, rewards, agreed, mix):
    """Flooding with no loss: round r brings every id at distance r + 1. Returns rounds."""
    n = rewards.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    dist = np.full((n, n), -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    diameter = 0
    for s in range(n):
        if not live[s]:
            continue
        dist[s, s] = 0
        queue[0] = s
        head, tail = 0, 1
        while head < tail:
            i = queue[head]
            head += 1
            for f in range(4):
                j = faces[i, f]
                if j >= 0 and dist[s, j] < 0:
                    dist[s, j] = dist[s, i] + 1
                    diameter = max(diameter, dist[s, j])
                    queue[tail] = j
                    tail += 1
    # The last new id arrives in round diameter - 1; then timeout quiet rounds.
    rounds = min(diameter + timeout, max_rounds)
    for i in range(n):
        total = 0.0
        count = 0
        for j in range(n):
            got = live[i] and 0 <= dist[i, j] <= rounds
            mix[i, j] = 1.0 if got else 0.0
            if got:
                total += rewards[j]
                count += 1
        agreed[i] = total / count if count else 0.0
    return rounds


# ---------------------------------------------------------------------------
# Algorithm 4: asynchronous push-sum gossip


@njit
def gossip(grid, pos, live, rewards, u, agreed, mix):
    """Push-sum with u (N x 2 x G: delays, partner choices) for this episode. Returns G.

    Module i activates at the running sums of its delays; activations run in
    time order (ties: lower id, then earlier activation). An activation keeps
    half of (s_R, s_C, w) and pushes the other half to the live face
    neighbour int(u * degree) in N, E, S, W order (none: it keeps all).
    """
    n = rewards.shape[0]
    g = u.shape[2]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    times = np.empty(n * g)
    for i in range(n):
        c = 0.0
        for k in range(g):
            c += u[i, 0, k]
            times[i * g + k] = c
    order = np.argsort(times, kind="mergesort")
    s = rewards.copy()
    w = np.ones(n)
    m = np.zeros((n, n))
    for i in range(n):
        m[i, i] = 1.0
    for idx in order:
        i = idx // g
        if not live[i]:
            continue
        deg = 0
        for f in range(4):
            if faces[i, f] >= 0:
                deg += 1
        if deg == 0:
            continue
        pick = int(u[i, 1, idx % g] * deg)
        j = -1
        for f in range(4):
            if faces[i, f] >= 0:
                if pick == 0:
                    j = faces[i, f]
                    break
                pick -= 1
        half = s[i] * 0.5
        s[i] = half
        s[j] += half
        half = w[i] * 0.5
        w[i] = half
        w[j] += half
        for k in range(n):
            half = m[i, k] * 0.5
            m[i, k] = half
            m[j, k] += half
    for i in range(n):
        agreed[i] = s[i] / w[i]
        for k in range(n):
            mix[i, k] = m[i, k] / w[i]
    return g


# ---------------------------------------------------------------------------
# Dispatch


@njit
def end_of_episode(cond, grid, pos, origin, rewards, dx, step_x, live, params, u_gossip, agreed, mix):
    """agreed / mix for condition cond at the episode's final configuration.

    step_x (N x 1) is agree-step's per-step estimate (from the play kernel),
    u_gossip the gossip uniforms of this episode (N x 2 x G; unused otherwise).
    """
    if cond == DGAPS:
        agreed[:] = rewards
        return True, 0
    if cond == DGAPS_MEAN or cond == CENTRAL:
        agreed[:] = dx
        return True, 0
    if cond == AGREE_STEP:
        agreed[:] = step_x[:, 0]
        return True, 0
    pairwise = params[P_PAIRWISE] != 0.0
    max_rounds = int(params[P_MAX_ROUNDS])
    if cond == AGREE_END or cond == AGREE_RC:
        agreed[:] = rewards
        with_m = cond == AGREE_RC
        rounds = average(grid, pos, origin, live, pairwise, params[P_TOLERANCE], max_rounds, agreed, with_m, mix)
        return not with_m, rounds
    if cond == FLOOD_ID:
        rounds = flood(grid, pos, live, int(params[P_FLOOD_TIMEOUT]), max_rounds, rewards, agreed, mix)
        return False, rounds
    if cond == GOSSIP:
        return False, gossip(grid, pos, live, rewards, u_gossip, agreed, mix)
    raise ValueError("unknown condition code")
