"""Exchanges as the fast engine computes them (docs/explanation/model.md and docs/explanation/agreement.md).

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
live module i, or -1; ``neighbourhood`` compacts them into the arrays the
rounds read (``mix_round``, whose vectors carry a pad slot, ``PAD``).
Defences (``agreement.bounds``, ``agreement.trim``) and a lying module
(``module_node.lies``): ``pin`` is the module whose value stays as it is in
every averaging round (a liar that keeps sharing its lie; -1: none),
``bound`` the largest |reward| a share may carry (inf: no bounds; a module
leaves a neighbour whose share exceeds it out of every round, as the cores
do when they reject its first share), ``trim`` the robust rule
(``module_node.agreement_math.trim_keep``), whose kept neighbours depend on
the values, so its counters' mixing matrix is built round by round.

Pairwise matchings use lattice-coordinate parity
(``module_node.agreement_math.partner_face``, the one copy of the rule):
``origin`` is the grid cell of lattice (0, 0). docs/explanation/same-run.md says why each
shortcut here gives the plain computation's bits.
"""

import numpy as np
from protocol.jit import njit

from coordinator.physics import rules
from module_node.agreement_math import PAIRWISE_STREAK, partner_face, trim_keep
from scenarios.conditions import CONDITIONS, ConditionName as C

DGAPS, DGAPS_MEAN, AGREE_STEP, AGREE_END, AGREE_RC, FLOOD_ID, GOSSIP, PARAMS, PARAMS_AGREE, CENTRAL = (
    CONDITIONS[name].code for name in
    (C.DGAPS, C.DGAPS_MEAN, C.AGREE_STEP, C.AGREE_END, C.AGREE_RC, C.FLOOD_ID, C.GOSSIP, C.PARAMS, C.PARAMS_AGREE,
     C.CENTRAL))

# Indices into the parameter vector.
(P_PAIRWISE, P_TOLERANCE, P_MAX_ROUNDS, P_STEP_EXCHANGES, P_FLOOD_TIMEOUT, P_GOSSIP_ROUNDS, P_ROUND_LIMIT,
 P_PARAMETER_ROUNDS) = range(8)

_FACES = (rules.N, rules.E, rules.S, rules.W)
PAD = -0.0
"""The value in the pad slot of mix_round's vectors: x + PAD == x for every double x."""


def pack_params(agreement) -> np.ndarray:
    """The ``[agreement]`` section (``scenarios.loader.Agreement``) as the kernels' float vector.

    Averaging reads the round limit and the stop tolerance (a budget, when
    there is one: that many rounds, no convergence test); flooding reads
    max_rounds.
    """
    a = agreement
    p = np.zeros(8)
    p[P_PAIRWISE] = float(a.update == "pairwise")
    p[P_TOLERANCE] = a.stop_tolerance
    p[P_MAX_ROUNDS] = a.max_rounds
    p[P_STEP_EXCHANGES] = a.step_exchanges
    p[P_FLOOD_TIMEOUT] = a.flood_timeout
    p[P_GOSSIP_ROUNDS] = a.gossip_rounds
    p[P_ROUND_LIMIT] = a.round_limit
    p[P_PARAMETER_ROUNDS] = a.parameter_rounds
    return p


# ---------------------------------------------------------------------------
# Neighbourhoods


@njit(leaf=True)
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


@njit
def neighbourhood(faces, live, pos, origin):
    """(nbr, deg, partner) for the rounds: nbr[i, :deg[i]] are i's live face
    neighbours in N, E, S, W order, the rest N (the pad slot, see mix_round);
    partner[m, i] is i's partner in pairwise matching m (rounds r with
    r & 3 == m), or -1."""
    n = faces.shape[0]
    nbr = np.empty((n, 4), dtype=np.int64)
    deg = np.empty(n, dtype=np.int64)
    partner = np.empty((4, n), dtype=np.int64)
    neighbourhood_into(faces, live, pos, origin, nbr, deg, partner)
    return nbr, deg, partner


@njit(leaf=True)
def neighbourhood_into(faces, live, pos, origin, nbr, deg, partner):
    """neighbourhood into the caller's arrays."""
    n = faces.shape[0]
    for i in range(n):
        deg[i] = 0
        for r in range(4):
            partner[r, i] = -1
        if not live[i]:
            continue
        for f in range(4):
            if faces[i, f] >= 0:
                nbr[i, deg[i]] = faces[i, f]
                deg[i] += 1
        for r in range(4):
            partner[r, i] = faces[i, partner_face(r, (pos[i, 0] - origin[0]) & 1, (pos[i, 1] - origin[1]) & 1)]
    for i in range(n):
        for f in range(deg[i], 4):
            nbr[i, f] = n  # the pad slot of a padded vector


# ---------------------------------------------------------------------------
# One synchronous round of averaging


@njit(leaf=True)
def mix_round(v, nbr, deg, partner, live, pairwise, r, new_v):
    """new_v = v after round r; v and new_v are padded: N values, then PAD in slot N.

    A neighbour sum runs over all four slots of nbr, the missing neighbours
    reading the pad: adding -0.0 leaves every double as it is (even +0.0),
    so the sum is bit for bit the one over the neighbours alone, without a
    branch; a module that is not live has no neighbours and divides by 1.
    """
    n = nbr.shape[0]
    if pairwise:
        for i in range(n):
            j = partner[r & 3, i]
            new_v[i] = v[i] if j < 0 or not live[i] else (v[i] + v[j]) / 2.0
    else:
        for i in range(n):
            new_v[i] = ((((v[i] + v[nbr[i, 0]]) + v[nbr[i, 1]]) + v[nbr[i, 2]]) + v[nbr[i, 3]]) / (1.0 + deg[i])
    new_v[n] = PAD


@njit
def padded(x):
    """x with the pad slot appended (mix_round's vectors)."""
    v = np.empty(x.shape[0] + 1)
    v[:-1] = x
    v[-1] = PAD
    return v


@njit
def average(grid, pos, origin, live, pairwise, tolerance, max_rounds, x, with_m, m, pin=-1, bound=np.inf,
            trim=False):
    """Average x in place to convergence (docs/explanation/agreement.md); m = mixing matrix if with_m. Returns rounds."""
    n = x.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    nbr, deg, partner = neighbourhood(faces, live, pos, origin)
    if bound < np.inf:
        _leave_out(x, bound, nbr, deg, partner)
    need = PAIRWISE_STREAK if pairwise else 1
    v = padded(x)
    if trim and not pairwise:
        rounds = _trimmed_rounds(v, nbr, deg, live, tolerance, max_rounds, pin, with_m, m)
    else:
        rounds = _rounds(v, np.empty(n + 1), np.zeros(n, dtype=np.int64), nbr, deg, partner, live, pairwise,
                         tolerance, max_rounds, need, pin)
        if with_m:
            mixing_matrix(nbr, deg, partner, live, pairwise, rounds, m, pin)
    x[:] = v[:n]
    return rounds


@njit(leaf=True)
def _leave_out(x, bound, nbr, deg, partner):
    """Every module's neighbours and partners without those whose value exceeds bound (its own is never checked)."""
    n = nbr.shape[0]
    for i in range(n):
        k = 0
        for f in range(deg[i]):
            j = nbr[i, f]
            if abs(x[j]) <= bound:
                nbr[i, k] = j
                k += 1
        for f in range(k, 4):
            nbr[i, f] = n
        deg[i] = k
        for r in range(4):
            j = partner[r, i]
            if j >= 0 and abs(x[j]) > bound:
                partner[r, i] = -1


@njit
def _trimmed_rounds(v, nbr, deg, live, tolerance, max_rounds, pin, with_m, m):
    """Neighbour rounds on the padded v with the trimmed rule (and m, the counters' weights, alongside). Rounds."""
    n = nbr.shape[0]
    new_v = np.empty(n + 1)
    keep = np.zeros((n, 4), dtype=np.bool_)
    vals = np.empty(4)
    kept = np.zeros(n, dtype=np.int64)
    if with_m:
        m[:, :] = np.eye(n)
    new_m = np.empty((n, n))
    rounds = 0
    while rounds < max_rounds:
        for i in range(n):
            for f in range(deg[i]):
                vals[f] = v[nbr[i, f]]
            kept[i] = trim_keep(v[i], vals, deg[i], keep[i], False)
            total = v[i]
            for f in range(deg[i]):
                if keep[i, f]:
                    total += v[nbr[i, f]]
            new_v[i] = total / (1.0 + kept[i])
        if pin >= 0:
            new_v[pin] = v[pin]
        new_v[n] = PAD
        if with_m:
            for i in range(n):
                for c in range(n):
                    acc = m[i, c]
                    if i != pin:
                        for f in range(deg[i]):
                            if keep[i, f]:
                                acc += m[nbr[i, f], c]
                        acc /= 1.0 + kept[i]
                    new_m[i, c] = acc
            m[:, :] = new_m
        done = True
        for i in range(n):
            done &= abs(new_v[i] - v[i]) < tolerance or not live[i]
        v[:] = new_v
        rounds += 1
        if done:
            break
    return rounds


@njit(leaf=True)
def _rounds(x, spare, streak, nbr, deg, partner, live, pairwise, tolerance, max_rounds, need, pin):
    """average's rounds on the padded x in place (spare: scratch of its size, streak: zeros). Returns the rounds."""
    n = nbr.shape[0]
    v, new_v = x, spare
    rounds = 0
    while rounds < max_rounds:
        mix_round(v, nbr, deg, partner, live, pairwise, rounds, new_v)
        if pin >= 0:
            new_v[pin] = v[pin]
        done = True
        if need == 1:  # no streaks to keep: one pass that the compiler can vectorise
            for i in range(n):
                done &= abs(new_v[i] - v[i]) < tolerance or not live[i]
        else:
            for i in range(n):
                if not live[i]:
                    continue
                if abs(new_v[i] - v[i]) < tolerance:
                    streak[i] += 1
                else:
                    streak[i] = 0
                if streak[i] < need:
                    done = False
        v, new_v = new_v, v
        rounds += 1
        if done:
            break
    if rounds & 1:
        for i in range(n):
            x[i] = spare[i]
    return rounds


@njit
def _round_matrix(nbr, deg, partner, live, pairwise, r, pin):
    """W with x(after round r) = W x(before): one round as a matrix, column k the round of e_k."""
    n = nbr.shape[0]
    w = np.empty((n, n))
    e = padded(np.zeros(n))
    col = np.empty(n + 1)
    for k in range(n):
        e[k] = 1.0
        mix_round(e, nbr, deg, partner, live, pairwise, r, col)
        if pin >= 0:
            col[pin] = e[pin]
        w[:, k] = col[:n]
        e[k] = 0.0
    return w


@njit
def mixing_matrix(nbr, deg, partner, live, pairwise, rounds, m, pin=-1):
    """m = the product of rounds 0 .. rounds-1 as a matrix, by repeated squaring.

    Averaging is linear, so this is what the rounds do to the identity matrix
    (to rounding: about 1e-15, not bit for bit) at a fraction of the cost.
    Pairwise rounds repeat with period 4: m = W_{q-1}..W_0 (W_3 W_2 W_1 W_0)^c.
    """
    if pairwise:
        base = _round_matrix(nbr, deg, partner, live, pairwise, 0, pin)
        for r in range(1, 4):
            base = _round_matrix(nbr, deg, partner, live, pairwise, r, pin) @ base
        cycles, rest = rounds // 4, rounds % 4
    else:
        base = _round_matrix(nbr, deg, partner, live, pairwise, 0, pin)
        cycles, rest = rounds, 0
    acc = np.eye(nbr.shape[0])
    while cycles:
        if cycles & 1:
            acc = acc @ base
        cycles >>= 1
        if cycles:
            base = base @ base
    for r in range(rest):
        acc = _round_matrix(nbr, deg, partner, live, pairwise, r, pin) @ acc
    m[:, :] = acc


@njit(leaf=True)
def step_exchange(grid, pos, origin, live, pairwise, first_round, k, x, faces, new_x, nbr, deg, partner):
    """agree-step: rounds first_round .. first_round + k - 1 on the configuration now.

    x and new_x are padded (N + 1; new_x, faces and the neighbourhood arrays are scratch).
    """
    live_faces(grid, pos, live, faces)
    neighbourhood_into(faces, live, pos, origin, nbr, deg, partner)
    for j in range(k):
        mix_round(x, nbr, deg, partner, live, pairwise, first_round + j, new_x)
        for i in range(x.shape[0]):
            x[i] = new_x[i]


# ---------------------------------------------------------------------------
# Algorithm 3: flooding by id


@njit
def flood(grid, pos, live, timeout, max_rounds, rewards, agreed, mix, bound=np.inf, trim=False):
    """Flooding with no loss: round r brings every id at distance r + 1. Returns rounds.

    bound: a flood whose reward exceeds it is neither kept nor forwarded by anyone but its origin; trim: each
    module drops the largest and the smallest reward it collected (trim_keep, always) with their counters."""
    n = rewards.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    dist, diameter = distances(faces, live)
    # The last new id arrives in round diameter - 1; then timeout quiet rounds.
    rounds = min(diameter + timeout, max_rounds)
    ids = np.empty(n, dtype=np.int64)
    vals = np.empty(n)
    keep = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        count = 0
        for j in range(n):
            got = live[i] and 0 <= dist[i, j] <= rounds and (j == i or abs(rewards[j]) <= bound)
            mix[i, j] = 0.0
            if got:
                ids[count] = j
                vals[count] = rewards[j]
                count += 1
        if trim:
            trim_keep(0.0, vals, count, keep, True)
        total = 0.0
        kept = 0
        for k in range(count):
            if not trim or keep[k]:
                mix[i, ids[k]] = 1.0
                total += vals[k]
                kept += 1
        agreed[i] = total / kept if kept else 0.0
    return rounds


@njit
def distances(faces, live):
    """(dist, diameter): hops between live modules over their faces (-1: not connected), and the largest."""
    n = faces.shape[0]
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
    return dist, diameter


# ---------------------------------------------------------------------------
# Algorithm 4: asynchronous push-sum gossip


@njit
def time_order(times, order):
    """order = the indices of times (all >= 0) by time, ties in index order: a stable argsort.

    A bucket sort: bucket int(t * scale) is monotone in t, so after a stable
    counting pass by bucket only entries of one bucket (about one each) can
    be out of order, and an insertion sort within buckets, stable too, puts
    them right; the result is exactly ``np.argsort(times, kind="mergesort")``.
    """
    size = times.shape[0]
    if size == 0:
        return
    top = times.max()
    scale = (size - 1) / top if top > 0.0 else 0.0
    start = np.zeros(size + 1, dtype=np.int64)
    bucket = np.empty(size, dtype=np.int64)
    for k in range(size):
        b = min(int(times[k] * scale), size - 1)
        bucket[k] = b
        start[b + 1] += 1
    for b in range(size):
        start[b + 1] += start[b]
    fill = start[:size].copy()
    for k in range(size):
        order[fill[bucket[k]]] = k
        fill[bucket[k]] += 1
    for b in range(size):
        for p in range(start[b] + 1, start[b + 1]):
            k = order[p]
            t = times[k]
            q = p
            while q > start[b] and times[order[q - 1]] > t:
                order[q] = order[q - 1]
                q -= 1
            order[q] = k


@njit
def activation_order(u):
    """Every gossip activation of an episode (u: N x 2 x G draws) in time order, as index i * G + k
    (module i's k-th): module i activates at the running sums of its delays u[i, 0]; ties, lower id first."""
    n, _, g = u.shape
    times = np.empty(n * g)
    for i in range(n):
        c = 0.0
        for k in range(g):
            c += u[i, 0, k]
            times[i * g + k] = c
    order = np.empty(n * g, dtype=np.int64)
    time_order(times, order)
    return order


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
    nbr, deg, _ = neighbourhood(faces, live, pos, np.zeros(2, dtype=np.int64))
    s = rewards.copy()
    w = np.ones(n)
    m = np.zeros((n, n))
    for i in range(n):
        m[i, i] = 1.0
    for idx in activation_order(u):
        i = idx // g
        if not live[i] or deg[i] == 0:
            continue
        j = nbr[i, int(u[i, 1, idx % g] * deg[i])]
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
# Parameter averaging (params, params-agree)


@njit
def average_parameters(grid, pos, live, theta, rounds, touched, dirty, sent_rows, sent_dirty, spare):
    """``rounds`` rounds of neighbour averaging of every live module's theta (N x 256 x 9), in place.

    theta_i <- (theta_i + sum_j theta_j) / (1 + |N(i)|), summed own table
    first, then the face neighbours in N, E, S, W order (the cores' order).
    Only the rows in ``touched`` are computed: every other row is zero in
    every table and stays zero. For the byte counts, ``sent_rows[r, i]`` is
    the rows module i sends in round r (those holding a nonzero bit),
    ``sent_dirty[r, i]`` how many of them changed since its previous share
    (``dirty``, N x 256, carried from episode to episode: rows changed by an
    update or a round). spare: scratch of theta's shape. Returns the modules' degrees.
    """
    n = pos.shape[0]
    faces = np.empty((n, 4), dtype=np.int64)
    live_faces(grid, pos, live, faces)
    nbr, deg, _ = neighbourhood(faces, live, pos, np.zeros(2, dtype=np.int64))
    rows = np.flatnonzero(touched)
    bits = theta.view(np.int64)
    for r in range(rounds):
        for i in range(n):
            sent_rows[r, i] = 0
            sent_dirty[r, i] = 0
            if not live[i] or deg[i] == 0:
                continue
            for o in rows:
                held = False
                for a in range(rules.N_ACTIONS):
                    held |= bits[i, o, a] != 0
                if held:
                    sent_rows[r, i] += 1
                    sent_dirty[r, i] += dirty[i, o]
                dirty[i, o] = False
        for i in range(n):
            if not live[i] or deg[i] == 0:
                continue
            for o in rows:
                for a in range(rules.N_ACTIONS):
                    t = theta[i, o, a]
                    for f in range(deg[i]):
                        t += theta[nbr[i, f], o, a]
                    spare[i, o, a] = t / (1.0 + deg[i])
        for i in range(n):
            if not live[i] or deg[i] == 0:
                continue
            for o in rows:
                for a in range(rules.N_ACTIONS):
                    if spare[i, o, a] != theta[i, o, a]:
                        dirty[i, o] = True
                    theta[i, o, a] = spare[i, o, a]
    return deg


# ---------------------------------------------------------------------------
# Dispatch


@njit
def end_of_episode(cond, grid, pos, origin, rewards, dx, step_x, live, params, u_gossip, agreed, mix, pin=-1,
                   bound=np.inf, trim=False):
    """agreed / mix for condition cond at the episode's final configuration.

    step_x (N x 1) is agree-step's per-step estimate (from the play kernel),
    u_gossip the gossip uniforms of this episode (N x 2 x G; unused otherwise);
    pin, bound and trim as in the module docstring (averaging and flooding only).
    """
    if cond == DGAPS or cond == PARAMS:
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
    if cond == AGREE_END or cond == AGREE_RC or cond == PARAMS_AGREE:
        agreed[:] = rewards
        with_m = cond == AGREE_RC
        rounds = average(grid, pos, origin, live, pairwise, params[P_TOLERANCE], int(params[P_ROUND_LIMIT]), agreed,
                         with_m, mix, pin, bound, trim)
        return not with_m, rounds
    if cond == FLOOD_ID:
        rounds = flood(grid, pos, live, int(params[P_FLOOD_TIMEOUT]), max_rounds, rewards, agreed, mix, bound, trim)
        return False, rounds
    if cond == GOSSIP:
        return False, gossip(grid, pos, live, rewards, u_gossip, agreed, mix)
    raise ValueError("unknown condition code")
