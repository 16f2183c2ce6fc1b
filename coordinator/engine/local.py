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
time step inside ``play_steps`` (docs/agreement.md).
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from protocol.jit import njit

from coordinator.engine import exchange_math as xm
from coordinator.physics import rules
from coordinator.physics.lattice import initial_cells
from protocol.streams import coordinator_stream, gossip_stream, module_streams
from module_node.gaps import Schedule, policy_row, sample_row, update_row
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
    """Exchange rounds used per episode: at its end, or T * k per-step rounds for agree-step (0: none)."""
    theta: np.ndarray
    """256 x 9 for central, N x 256 x 9 otherwise."""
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
    no_x = np.zeros((n, 1))
    return play_steps(grid, pos, theta, shared, beta, synchronous, u_dec, u_perm, hist_o, hist_a, live,
                      0, False, np.zeros(2, dtype=np.int64), no_x)


@njit
def play_steps(grid, pos, theta, shared, beta, synchronous, u_dec, u_perm, hist_o, hist_a, live,
               step_k, pairwise, origin, step_x):
    """play_episode, plus agree-step when step_k > 0: step_x (N x 1) starts at 0,
    gains each module's x-displacement of a step, then step_k exchanges."""
    n = pos.shape[0]
    steps = u_dec.shape[1]
    probs = np.empty(rules.N_ACTIONS)
    chosen = np.empty(n, dtype=np.int64)
    moves = 0
    before = pos[:, 0].copy()
    faces = np.empty((n, 4), dtype=np.int64)
    new_x = np.empty((n, 1))
    if step_k > 0:
        step_x[:, :] = 0.0
    for t in range(steps):
        order = np.argsort(u_perm[t], kind="mergesort")
        if synchronous:
            for i in range(n):
                if live[i]:
                    o = rules.observe(grid, pos, i)
                    policy_row(theta[0 if shared else i, o], beta, probs)
                    chosen[i] = sample_row(probs, u_dec[i, t])
                    hist_o[i, t] = o
                    hist_a[i, t] = chosen[i]
            for k in range(n):
                i = order[k]
                if live[i] and rules.apply_move(grid, pos, i, chosen[i]):
                    moves += 1
        else:
            for k in range(n):
                i = order[k]
                if not live[i]:
                    continue
                o = rules.observe(grid, pos, i)
                policy_row(theta[0 if shared else i, o], beta, probs)
                a = sample_row(probs, u_dec[i, t])
                hist_o[i, t] = o
                hist_a[i, t] = a
                if rules.apply_move(grid, pos, i, a):
                    moves += 1
        if step_k > 0:
            for i in range(n):
                if live[i]:
                    step_x[i, 0] += pos[i, 0] - before[i]
                    before[i] = pos[i, 0]
            xm.step_exchange(grid, pos, origin, live, pairwise, t * step_k, step_k, step_x, faces, new_x)
    return moves


@njit
def learn(theta_i, hist_o, hist_a, weights, live, step, beta, counts, rows, seen, scratch):
    """theta_i += step * (C - C_o pi) with C = sum_j weights[j] C_j from the histories.

    counts (256 x 9), rows (256) and seen (256) are scratch, left clean.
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
        if step != 0.0:
            update_row(theta_i[o], counts[o], step, beta, scratch)
        counts[o, :] = 0.0
        seen[o] = False


@njit
def run_chunk(
    cond, theta, init_grid, init_pos, origin, synchronous, u_dec, u_perm, u_gossip, alphas, betas,
    scale, params, dx_out, moves_out, rounds_out, actions_out, agreed_out, record,
):
    """Play and learn len(alphas) episodes; theta is updated in place.

    u_gossip is episodes x N x 2 x G (gossip only; G = 0 otherwise); scale
    multiplies alpha (the scenario's alpha_scale where the condition is scaled, else 1).
    """
    n = init_pos.shape[0]
    steps = u_dec.shape[2]
    shared = cond == xm.CENTRAL
    step_k = int(params[xm.P_STEP_EXCHANGES]) if cond == xm.AGREE_STEP else 0
    pairwise = params[xm.P_PAIRWISE] != 0.0
    step_x = np.zeros((n, 1))
    live = np.ones(n, dtype=np.bool_)
    hist_o = np.zeros((n, steps), dtype=np.int64)
    hist_a = np.zeros((n, steps), dtype=np.int64)
    rewards = np.empty(n)
    agreed = np.empty(n)
    mix = np.empty((n, n))
    counts = np.zeros((rules.N_OBSERVATIONS, rules.N_ACTIONS))
    rows = np.empty(rules.N_OBSERVATIONS, dtype=np.int64)
    seen = np.zeros(rules.N_OBSERVATIONS, dtype=np.bool_)
    scratch = np.empty(rules.N_ACTIONS)
    for e in range(alphas.shape[0]):
        grid = init_grid.copy()
        pos = init_pos.copy()
        beta = betas[e]
        moves = play_steps(grid, pos, theta, shared, beta, synchronous, u_dec[e], u_perm[e], hist_o, hist_a, live,
                           step_k, pairwise, origin, step_x)
        for i in range(n):
            rewards[i] = float(pos[i, 0] - init_pos[i, 0])
        dx = rewards.mean()
        dx_out[e] = dx
        moves_out[e] = moves
        # Each condition gives per-module rewards and counter weights.
        own_counters, rounds = xm.end_of_episode(
            cond, grid, pos, origin, rewards, dx, step_x, live, params, u_gossip[e], agreed, mix)
        rounds_out[e] = rounds + steps * step_k
        if record:
            for i in range(n):
                agreed_out[e, i] = agreed[i]
                for t in range(steps):
                    actions_out[e, t, i] = hist_a[i, t]
        alpha = alphas[e] * scale
        if shared:
            learn(theta[0], hist_o, hist_a, np.ones(n), live, alpha * dx, beta, counts, rows, seen, scratch)
            continue
        eye = np.zeros(n)
        for i in range(n):
            if not live[i]:
                continue
            if own_counters:
                eye[i] = 1.0
                learn(theta[i], hist_o, hist_a, eye, live, alpha * agreed[i], beta, counts, rows, seen, scratch)
                eye[i] = 0.0
            else:
                learn(theta[i], hist_o, hist_a, mix[i], live, alpha * agreed[i], beta, counts, rows, seen, scratch)


# ---------------------------------------------------------------------------
# Driver


def condition_params(scenario: Scenario) -> np.ndarray:
    """The agreement section as the kernel's float parameter vector (see exchange_math)."""
    a = scenario.agreement
    return xm.pack_params(
        pairwise=a.update == "pairwise",
        tolerance=a.tolerance,
        max_rounds=a.max_rounds,
        step_exchanges=a.step_exchanges,
        flood_timeout=a.flood_timeout,
        gossip_rounds=a.gossip_rounds,
    )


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
    for first in range(0, total, CHUNK):
        k = min(CHUNK, total - first)
        # Decisions: module i's stream, one double per decision, in time order.
        u_dec = np.stack([r.random(k * steps).reshape(k, steps) for r in mod_rngs], axis=1)
        # Order keys: N doubles per step from the coordinator's stream.
        u_perm = coord_rng.random(k * steps * n).reshape(k, steps, n)
        # Gossip: module i's stream, per episode G delays then G partner choices.
        u_gossip = np.zeros((k, n, 2, 0))
        if gossip_rounds:
            u_gossip = np.stack([r.random(k * 2 * gossip_rounds).reshape(k, 2, gossip_rounds) for r in gossip_rngs], axis=1)
        sl = slice(first, first + k)
        run_chunk(
            rule.code, theta, grid, pos, origin, synchronous, u_dec, u_perm, u_gossip, alphas[sl], betas[sl],
            lr.alpha_scale if rule.scaled else 1.0, params, dx[sl], moves[sl], rounds[sl],
            actions[sl] if record_actions else actions, agreed[sl] if record_actions else agreed, record_actions,
        )
        if progress is not None:
            progress(dx[sl])
    return RunResult(
        dx=dx, alpha=alphas, beta=betas, moves=moves, rounds=rounds,
        theta=theta[0] if rule.shared else theta,
        actions=actions if record_actions else None,
        agreed=agreed if record_actions else None,
    )
