"""The fast in-process engine: whole learning runs inside compiled kernels.

Core objects: ``RunResult`` (what a run produces), ``run_local`` (one learning run) and the
kernels ``run_chunk`` / ``play_episode``. The engine draws its random numbers
with numpy from the streams of ``protocol.streams`` a chunk of episodes at
a time and hands them to the kernel, so every driver that consumes the same
streams in the same order (the zenoh runtime does) computes the same run.

Every condition is expressed the same way at an episode's end: a reward per
module ``R`` and a counter-mixing matrix ``M`` (module i learns from
sum_j M[i, j] C_j). Own counters are M = I; central is one shared theta with
M = ones. The agreement conditions fill R and M in
``coordinator.engine.exchange_math``; agree-step's estimate is averaged after every
time step inside ``play_steps`` (docs/explanation/agreement.md).

A lying module (``module_node.lies``, the scenario's one ``lie`` event) is
``LieSpec``: ``_lie`` turns its reward and its row of the histories the
modules learn from into what it shares, after the episode's dx is taken
(the metrics are the robot's true motion; the recorded actions its true
actions), and pins its value in the averaging rounds. The defences are the
scenario's ``agreement.bounds`` (|R| <= T) and ``agreement.trim``.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from protocol.jit import njit

from coordinator.engine import exchange_math as xm
from coordinator.engine import wire_bytes as wb
from coordinator.physics import rules
from coordinator.physics.lattice import initial_cells
from module_node import lies
from protocol.streams import coordinator_stream, gossip_stream, lie_stream, module_streams
from module_node.gaps import Schedule, policy_row, row_total, sample_row, update_row_with
from protocol.experience import TABLE_SHAPE
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario

CHUNK = 500
"""Episodes per kernel call: bounds memory for the random draws and progress granularity."""


@dataclass(slots=True)
class RunResult:
    """One learning run: per-episode metrics and the final parameters."""

    dx: np.ndarray
    """Centre-of-mass displacement per episode."""
    alpha: np.ndarray
    """Learning rate per episode (before any alpha_scale)."""
    beta: np.ndarray
    """Inverse temperature per episode."""
    moves: np.ndarray
    """Successful module moves per episode."""
    rounds: np.ndarray
    """Exchange rounds used per episode: at its end (with the k parameter rounds), or T * k per-step rounds for
    agree-step (0: none)."""
    theta: np.ndarray
    """256 x 9 for central, N x 256 x 9 otherwise."""
    wire: np.ndarray | None = None
    """Bytes the exchange put on the wire per episode, every sender (``coordinator.engine.wire_bytes``)."""
    delta: np.ndarray | None = None
    """wire, with every parameter share carrying only the rows changed since its sender's previous share."""
    actions: np.ndarray | None = None
    """episodes x T x N chosen actions, when recorded."""
    agreed: np.ndarray | None = None
    """episodes x N: the reward each module learned from, when recorded (with the actions)."""


# ---------------------------------------------------------------------------
# Geometry: a grid big enough that no module reaches its border in T steps.


def grid_origin(steps: int, ground: bool = True) -> np.ndarray:
    """The grid cell of lattice (0, 0) in ``initial_state``'s grid."""
    margin = steps + 2
    return np.array([margin, 1 if ground else margin], dtype=np.int64)


def initial_state(modules: int, width: int, steps: int, ground: bool = True):
    """The start grid and positions, with a margin of steps + 2 cells all round."""
    cells = np.array(initial_cells(modules, width), dtype=np.int64)
    margin = steps + 2
    height = modules + 2 * margin if not ground else modules + margin + 1
    grid = np.zeros((width + 2 * margin, height), dtype=np.int32)
    origin = grid_origin(steps, ground)
    if ground:
        grid[:, 0] = rules.GROUND
    pos = cells + origin
    grid[pos[:, 0], pos[:, 1]] = np.arange(1, modules + 1, dtype=np.int32)
    return grid, pos


# ---------------------------------------------------------------------------
# Kernels


@njit
def play_episode(grid, pos, theta, shared, beta, synchronous, u_dec, u_perm, hist_o, hist_a, live):
    """Run T steps in place; fill hist_o/hist_a (N x T); return the moves made.

    theta is indexed by module (theta[0] when shared). u_dec is N x T (the
    modules' decision uniforms), u_perm is T x N (the coordinator's order keys:
    each step the live modules act in ascending key order).
    """
    n = pos.shape[0]
    owner = np.zeros(n, dtype=np.int64) if shared else np.arange(n)
    probs, stamp = policy_cache(theta.shape[0])
    return play_steps(grid, pos, theta, owner, beta, synchronous, u_dec, u_perm, hist_o, hist_a, live,
                      0, False, np.zeros(2, dtype=np.int64), np.zeros((n, 1)), probs, stamp, 1, play_scratch(n),
                      np.zeros(wb.PARAMETER_SHARE + 1, dtype=np.int64), 0, np.zeros(1, dtype=np.int64))


@njit
def policy_cache(tables):
    """An empty policy cache for ``cached_policy``: (probs, stamp) per table and row (stamp 0: never)."""
    return (np.empty((tables, rules.N_OBSERVATIONS, rules.N_ACTIONS)),
            np.zeros((tables, rules.N_OBSERVATIONS), dtype=np.int64))


@njit
def play_scratch(n):
    """play_steps' working arrays for N modules, allocated once by its caller."""
    return (np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
            np.empty((n, 4), dtype=np.int64), np.empty(n + 1), np.empty(n + 1), np.empty((n, 4), dtype=np.int64),
            np.empty(n, dtype=np.int64), np.empty((4, n), dtype=np.int64),
            np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.int64))


@njit(leaf=True)
def act_order(keys, order):
    """order = the indices of keys in ascending order, ties in index order (a stable argsort).

    An insertion sort: for the few keys of one step it beats a general sort,
    and it is stable, so it gives exactly ``np.argsort(keys, kind="mergesort")``.
    """
    for k in range(keys.shape[0]):
        j = k
        v = keys[k]
        while j > 0 and keys[order[j - 1]] > v:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k


@njit(leaf=True)
def cached_policy(theta, k, o, beta, probs, stamp, now):
    """Make probs[k, o] pi of theta[k, o] at beta, once per episode (stamp[k, o] == now: it is already)."""
    if stamp[k, o] != now:
        policy_row(theta[k, o], beta, probs[k, o])
        stamp[k, o] = now


@njit(leaf=True)
def play_steps(grid, pos, theta, owner, beta, synchronous, u_dec, u_perm, hist_o, hist_a, live,
               step_k, pairwise, origin, step_x, probs, stamp, now, scratch, base, e, wire):
    """play_episode, plus agree-step when step_k > 0: step_x (N x 1) starts at 0,
    gains each module's x-displacement of a step, then step_k exchanges, whose
    bytes (``wire_bytes.step_bytes``, episode e, the kinds' ``base`` sizes) add to wire[0].

    Module i decides with theta[owner[i]] (a table bitwise equal to its own);
    probs/stamp/now are the episode's policy cache (``cached_policy``): theta
    does not change within an episode, so each row's policy is computed once.
    scratch is ``play_scratch(N)``.
    """
    chosen, order, before, faces, x, new_x, nbr, deg, partner, seen, stack = scratch
    n = pos.shape[0]
    steps = u_dec.shape[1]
    moves = 0
    for i in range(n):
        before[i] = pos[i, 0]
    if step_k > 0:
        for i in range(n):
            step_x[i, 0] = 0.0
    for t in range(steps):
        act_order(u_perm[t], order)
        if synchronous:
            for i in range(n):
                if live[i]:
                    o = rules.observe(grid, pos, i)
                    cached_policy(theta, owner[i], o, beta, probs, stamp, now)
                    chosen[i] = sample_row(probs[owner[i], o], u_dec[i, t])
                    hist_o[i, t] = o
                    hist_a[i, t] = chosen[i]
            for k in range(n):
                i = order[k]
                if live[i] and rules.apply_move_with(grid, pos, i, chosen[i], seen, stack):
                    moves += 1
        else:
            for k in range(n):
                i = order[k]
                if not live[i]:
                    continue
                o = rules.observe(grid, pos, i)
                cached_policy(theta, owner[i], o, beta, probs, stamp, now)
                a = sample_row(probs[owner[i], o], u_dec[i, t])
                hist_o[i, t] = o
                hist_a[i, t] = a
                if rules.apply_observed(grid, pos, i, a, o, seen, stack):
                    moves += 1
        if step_k > 0:
            for i in range(n):
                if live[i]:
                    step_x[i, 0] += pos[i, 0] - before[i]
                    before[i] = pos[i, 0]
                x[i] = step_x[i, 0]
            x[n] = xm.PAD
            xm.step_exchange(grid, pos, origin, live, pairwise, t * step_k, step_k, x, faces, new_x, nbr, deg, partner)
            wire[0] += wb.step_bytes(base, e, t * step_k, step_k, nbr, deg, partner, live, pairwise)
            for i in range(n):
                step_x[i, 0] = x[i]
    return moves


@njit(leaf=True)
def learn(theta_i, hist_o, hist_a, weights, live, step, beta, counts, rows, seen, scratch, probs, stamp, now):
    """theta_i += step * (C - C_o pi) with C = sum_j weights[j] C_j from the histories.

    counts (256 x 9), rows (256) and seen (256) are scratch, left clean; rows[:r]
    keeps the r rows touched, which it returns. probs/stamp/now are the cache
    of a table bitwise equal to theta_i before this update (rows found there
    need no new policy).
    """
    n, steps = hist_o.shape
    nrows = 0
    for j in range(n):
        w = weights[j]
        if w == 0.0 or not live[j]:
            continue
        for t in range(steps):
            o = hist_o[j, t]
            counts[o, hist_a[j, t]] += w
            if not seen[o]:
                seen[o] = True
                rows[nrows] = o
                nrows += 1
    for r in range(nrows):
        o = rows[r]
        c_o = row_total(counts[o])
        if step != 0.0 and c_o != 0.0:
            if stamp[o] == now:
                update_row_with(theta_i[o], counts[o], c_o, step, probs[o])
            else:
                policy_row(theta_i[o], beta, scratch)
                update_row_with(theta_i[o], counts[o], c_o, step, scratch)
        for a in range(counts.shape[1]):
            counts[o, a] = 0.0
        seen[o] = False
    return nrows


@dataclass(frozen=True, slots=True)
class LieSpec:
    """The run's lie as the kernel reads it (module -1: nobody lies)."""

    module: int = -1
    code: int = 0
    first: int = 0
    until: int = -1
    """The first episode it no longer lies in (-1: it lies to the end)."""

    @staticmethod
    def of(scenario: Scenario) -> "LieSpec":
        e = lies.lie_event(scenario.faults)
        if e is None:
            return LieSpec()
        return LieSpec(e.module, lies.CODES[e.what], e.episode, e.episode + e.duration if e.duration else -1)


@njit(leaf=True)
def _lie(lie, ge, rewards, hist_o, hist_a, lie_o, lie_a, u_lie, stale_o, stale_a, stale_r, live):
    """If module lie[0] lies in global episode ge: its shared reward into rewards, the histories the modules
    learn from into lie_o / lie_a, and its id (the pinned module); else -1 (learn from hist_o / hist_a)."""
    i, code, first, until = lie[0], lie[1], lie[2], lie[3]
    if i < 0 or ge < first or (until >= 0 and ge >= until) or not live[i]:
        return -1
    n, steps = hist_o.shape
    if ge == first:
        stale_r[0] = rewards[i]
        for t in range(steps):
            stale_o[t] = hist_o[i, t]
            stale_a[t] = hist_a[i, t]
    rewards[i] = lies.lied_reward(code, rewards[i], stale_r[0], float(steps))
    for j in range(n):  # no slice copies: a leaf kernel allocates nothing
        for t in range(steps):
            lie_o[j, t] = hist_o[j, t]
            lie_a[j, t] = hist_a[j, t]
    if code == lies.COUNTERS:
        lies.random_history(u_lie, lie_o[i], lie_a[i])
    elif code == lies.STALE:
        for t in range(steps):
            lie_o[i, t] = stale_o[t]
            lie_a[i, t] = stale_a[t]
    return i


@njit(leaf=True)
def _owners(same, owner):
    """owner[i]: the first module of i's run of bitwise-equal tables (same[i]: theta[i] equals theta[i - 1])."""
    for i in range(owner.shape[0]):
        owner[i] = owner[i - 1] if i > 0 and same[i] else i


@njit(leaf=True)
def _same_inputs(mix, i, step, last_step):
    """Whether module i learns from what module i - 1 just learned from (weights and step)."""
    if step != last_step:
        return False
    for j in range(mix.shape[1]):
        if mix[i, j] != mix[i - 1, j]:
            return False
    return True


@njit
def _learn_modules(theta, hist_o, hist_a, live, alpha, agreed, mix, own_counters, beta, work, probs, stamp, now,
                   owner, same, touched, dirty):
    """Every live module's update of one episode (not central's); the rows updated join touched and dirty.

    work is (counts, rows, seen, scratch, eye) as ``learn`` and the own-counter
    weights need them. A module whose table is bitwise its predecessor's and
    that learns from exactly what its predecessor learned from copies the
    predecessor's updated rows.
    """
    counts, rows, seen, scratch, eye = work
    n = theta.shape[0]
    nrows = 0
    last = np.nan  # the step of module i - 1 when it learned this episode
    for i in range(n):
        if not live[i]:
            same[i] = False
            last = np.nan
            continue
        step = alpha * agreed[i]
        k = owner[i]
        if i > 0 and same[i] and not own_counters and _same_inputs(mix, i, step, last):
            for r in range(nrows):
                theta[i, rows[r]] = theta[i - 1, rows[r]]
        else:
            same[i] = False
            if own_counters:
                eye[i] = 1.0
                nrows = learn(theta[i], hist_o, hist_a, eye, live, step, beta, counts, rows, seen, scratch,
                              probs[k], stamp[k], now)
                eye[i] = 0.0
            else:
                nrows = learn(theta[i], hist_o, hist_a, mix[i], live, step, beta, counts, rows, seen, scratch,
                              probs[k], stamp[k], now)
        if step != 0.0:
            for r in range(nrows):
                touched[rows[r]] = True
                dirty[i, rows[r]] = True
        last = step


@njit
def run_chunk(
    cond, theta, init_grid, init_pos, origin, synchronous, u_dec, u_perm, u_gossip, alphas, betas,
    scale, params, base, first, dx_out, moves_out, rounds_out, wire_out, delta_out, actions_out, agreed_out, record,
    carry, lie, u_lie, stale_o, stale_a, stale_r, bound, trim,
):
    """Play and learn len(alphas) episodes, the first being episode ``first``; theta is updated in place.

    lie (module, code, first, until as int64), u_lie (episodes x T, its
    random counters' doubles) and the stale arrays: the lie (``_lie``);
    bound, trim: the defences (exchange_math).

    u_dec is N x episodes x T, u_perm episodes x T x N, u_gossip N x episodes
    x 2 x G (gossip only; G = 0 otherwise), each with room for at least
    len(alphas) episodes; scale multiplies alpha (the scenario's alpha_scale
    where the condition is scaled, else 1). wire_out gets each episode's
    exchange bytes (``wire_bytes``, base its ``message_bases``), delta_out the same with parameter shares
    carrying only the rows changed since the sender's previous share.
    carry = (same, touched, dirty), carried from chunk to chunk: same (N)
    marks tables bitwise equal to the previous module's (such modules share
    their policy cache, and copy updated rows when they learn the same;
    flood-id: every module learns the same from the same tables), touched
    (256) the rows any update reached, dirty (N x 256) the rows of each
    module changed since its last parameter share.
    """
    same, touched, dirty = carry
    n = init_pos.shape[0]
    steps = u_dec.shape[2]
    shared = cond == xm.CENTRAL
    step_k = int(params[xm.P_STEP_EXCHANGES]) if cond == xm.AGREE_STEP else 0
    theta_k = int(params[xm.P_PARAMETER_ROUNDS]) if cond == xm.PARAMS or cond == xm.PARAMS_AGREE else 0
    pairwise = params[xm.P_PAIRWISE] != 0.0
    step_x = np.zeros((n, 1))
    live = np.ones(n, dtype=np.bool_)
    hist_o = np.zeros((n, steps), dtype=np.int64)
    hist_a = np.zeros((n, steps), dtype=np.int64)
    rewards = np.empty(n)
    agreed = np.empty(n)
    mix = np.empty((n, n))
    work = (np.zeros((rules.N_OBSERVATIONS, rules.N_ACTIONS)), np.empty(rules.N_OBSERVATIONS, dtype=np.int64),
            np.zeros(rules.N_OBSERVATIONS, dtype=np.bool_), np.empty(rules.N_ACTIONS), np.zeros(n))
    owner = np.zeros(n, dtype=np.int64)
    ones = np.ones(n)
    wire = np.zeros(1, dtype=np.int64)
    sent_rows = np.zeros((theta_k, n), dtype=np.int64)
    sent_dirty = np.zeros((theta_k, n), dtype=np.int64)
    spare = np.zeros(theta.shape) if theta_k else np.zeros((1, 1, 1))
    probs, stamp = policy_cache(theta.shape[0])
    scratch = play_scratch(n)
    lie_o = np.zeros((n, steps), dtype=np.int64)
    lie_a = np.zeros((n, steps), dtype=np.int64)
    for e in range(alphas.shape[0]):
        now = e + 1
        if not shared:
            _owners(same, owner)
        grid = init_grid.copy()
        pos = init_pos.copy()
        beta = betas[e]
        wire[0] = 0
        moves = play_steps(grid, pos, theta, owner, beta, synchronous, u_dec[:, e], u_perm[e], hist_o, hist_a, live,
                           step_k, pairwise, origin, step_x, probs, stamp, now, scratch, base, first + e, wire)
        for i in range(n):
            rewards[i] = float(pos[i, 0] - init_pos[i, 0])
        dx = rewards.mean()
        dx_out[e] = dx
        moves_out[e] = moves
        pin = _lie(lie, first + e, rewards, hist_o, hist_a, lie_o, lie_a, u_lie[e], stale_o, stale_a,
                   stale_r, live)
        learn_o, learn_a = (hist_o, hist_a) if pin < 0 else (lie_o, lie_a)
        # Each condition gives per-module rewards and counter weights.
        own_counters, rounds = xm.end_of_episode(
            cond, grid, pos, origin, rewards, dx, step_x, live, params, u_gossip[:, e], agreed, mix, pin, bound, trim)
        rounds_out[e] = rounds + steps * step_k + theta_k
        wire[0] += wb.episode_bytes(cond, base, first + e, grid, pos, origin, live, rewards, params, rounds,
                                    learn_o, learn_a, u_gossip[:, e])
        wire_out[e] = wire[0]
        delta_out[e] = wire[0]
        if record:
            for i in range(n):
                agreed_out[e, i] = agreed[i]
                for t in range(steps):
                    actions_out[e, t, i] = hist_a[i, t]
        alpha = alphas[e] * scale
        if shared:
            learn(theta[0], learn_o, learn_a, ones, live, alpha * dx, beta, work[0], work[1], work[2], work[3],
                  probs[0], stamp[0], now)
            continue
        _learn_modules(theta, learn_o, learn_a, live, alpha, agreed, mix, own_counters, beta, work, probs, stamp, now,
                       owner, same, touched, dirty)
        if theta_k:
            deg = xm.average_parameters(grid, pos, live, theta, theta_k, touched, dirty, sent_rows, sent_dirty, spare)
            wire_out[e] += wb.parameter_bytes(base, first + e, sent_rows, deg, live)
            delta_out[e] += wb.parameter_bytes(base, first + e, sent_dirty, deg, live)
            same[:] = False


# ---------------------------------------------------------------------------
# Driver


def condition_params(scenario: Scenario) -> np.ndarray:
    """The agreement section as the kernel's float parameter vector (see exchange_math)."""
    return xm.pack_params(scenario.agreement)


def run_local(
    scenario: Scenario,
    condition: str,
    *,
    seed: int = 0,
    run: int = 0,
    episodes: int | None = None,
    record_actions: bool = False,
    progress: Callable[[np.ndarray], None] | None = None,
) -> RunResult:
    """One learning run of scenario under condition; progress(dx) after every chunk, with the chunk's dx."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r} (known: {', '.join(CONDITIONS)})")
    rule = CONDITIONS[condition]
    n, width = scenario.robot.modules, scenario.robot.width
    steps = scenario.episode.steps
    total = scenario.episode.episodes if episodes is None else episodes
    lr = scenario.learning
    alpha_s = Schedule(lr.alpha_start, lr.alpha_end, lr.alpha_decay)
    beta_s = Schedule(lr.beta_start, lr.beta_end, lr.beta_decay)
    grid, pos = initial_state(n, width, steps, scenario.robot.ground)
    origin = grid_origin(steps, scenario.robot.ground)
    theta = np.zeros((1 if rule.shared else n, *TABLE_SHAPE))
    mod_rngs = module_streams(seed, run, n)
    coord_rng = coordinator_stream(seed, run)
    gossip_rounds = scenario.agreement.gossip_rounds if rule.exchange == "gossip" else 0
    gossip_rngs = [gossip_stream(seed, run, i) for i in range(n)] if gossip_rounds else []
    params = condition_params(scenario)
    synchronous = scenario.episode.schedule == "synchronous"
    dx = np.empty(total)
    moves = np.empty(total, dtype=np.int64)
    rounds = np.zeros(total, dtype=np.int64)
    actions = np.zeros((total, steps, n), dtype=np.int8) if record_actions else np.zeros((1, 1, 1), dtype=np.int8)
    agreed = np.zeros((total, n)) if record_actions else np.zeros((1, 1))
    alphas = alpha_s.values(0, total)
    betas = beta_s.values(0, total)
    # Carried from chunk to chunk: every table starts at zero, no row touched, none changed since a share.
    carry = (np.ones(n, dtype=np.bool_), np.zeros(TABLE_SHAPE[0], dtype=np.bool_),
             np.zeros((n, TABLE_SHAPE[0]), dtype=np.bool_))
    base = wb.message_bases()
    wire = np.zeros(total, dtype=np.int64)
    delta = np.zeros(total, dtype=np.int64)
    # Module-major buffers, reused chunk after chunk, filled by each stream in its draw order.
    chunk = min(CHUNK, total)
    u_dec = np.empty((n, chunk, steps))
    u_perm = np.empty((chunk, steps, n))
    u_gossip = np.empty((n, chunk, 2, gossip_rounds))
    spec = LieSpec.of(scenario)
    lie = np.array([spec.module, spec.code, spec.first, spec.until], dtype=np.int64)
    lie_rng = lie_stream(seed, run) if spec.module >= 0 else None
    u_lie = np.zeros((chunk, steps))
    stale_o, stale_a, stale_r = np.zeros(steps, dtype=np.int64), np.zeros(steps, dtype=np.int64), np.zeros(1)
    bound = float(steps) if scenario.agreement.bounds else np.inf
    for first in range(0, total, CHUNK):
        k = min(CHUNK, total - first)
        # Decisions: module i's stream, one double per decision, in time order.
        for i, r in enumerate(mod_rngs):
            r.random(out=u_dec[i, :k].reshape(-1))
        # Order keys: N doubles per step from the coordinator's stream.
        coord_rng.random(out=u_perm[:k].reshape(-1))
        # Gossip: module i's stream, per episode G delays then G partner choices.
        for i, r in enumerate(gossip_rngs):
            r.random(out=u_gossip[i, :k].reshape(-1))
        # A lie's random counters: T doubles per episode (module_node.lies).
        if lie_rng is not None:
            lie_rng.random(out=u_lie[:k].reshape(-1))
        sl = slice(first, first + k)
        run_chunk(
            rule.code, theta, grid, pos, origin, synchronous, u_dec, u_perm, u_gossip, alphas[sl], betas[sl],
            lr.alpha_scale if rule.scaled else 1.0, params, base, first, dx[sl], moves[sl], rounds[sl], wire[sl],
            delta[sl], actions[sl] if record_actions else actions, agreed[sl] if record_actions else agreed,
            record_actions, carry, lie, u_lie, stale_o, stale_a, stale_r, bound, scenario.agreement.trim,
        )
        if progress is not None:
            progress(dx[sl])
    return RunResult(
        dx=dx, alpha=alphas, beta=betas, moves=moves, rounds=rounds,
        theta=theta[0] if rule.shared else theta, wire=wire, delta=delta,
        actions=actions if record_actions else None,
        agreed=agreed if record_actions else None,
    )
