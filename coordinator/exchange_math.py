"""End-of-episode exchanges as the fast engine computes them.

Core objects: the condition codes (``DGAPS`` ... ``CENTRAL``, in the order of
``CONDITION_NAMES``), ``pack_params`` (the agreement settings as a float
vector the kernels read) and the compiled ``end_of_episode``, which turns the
modules' own rewards into the reward each module learns from (``agreed``) and
the counter-mixing matrix (``mix``: module i learns from sum_j mix[i, j] C_j).

It returns (own_counters, scaled, rounds): whether every module uses only its
own counters (mix is then not filled), whether alpha is multiplied by
alpha_scale, and how many exchange rounds were used.
"""

import numpy as np
from numba import njit

from scenarios.loader import CONDITIONS

CONDITION_NAMES = CONDITIONS
DGAPS, DGAPS_MEAN, AGREE_STEP, AGREE_END, AGREE_RC, FLOOD_ID, GOSSIP, CENTRAL = range(8)
assert CONDITION_NAMES[CENTRAL] == "central" and CONDITION_NAMES[DGAPS_MEAN] == "dgaps-mean"

# Indices into the parameter vector.
P_PAIRWISE, P_TOLERANCE, P_MAX_ROUNDS, P_STEP_EXCHANGES, P_FLOOD_TIMEOUT, P_GOSSIP_ROUNDS = range(6)

IMPLEMENTED = ("dgaps", "dgaps-mean", "central")


def pack_params(*, pairwise, tolerance, max_rounds, step_exchanges, flood_timeout, gossip_rounds) -> np.ndarray:
    p = np.zeros(6)
    p[P_PAIRWISE] = float(pairwise)
    p[P_TOLERANCE] = tolerance
    p[P_MAX_ROUNDS] = max_rounds
    p[P_STEP_EXCHANGES] = step_exchanges
    p[P_FLOOD_TIMEOUT] = flood_timeout
    p[P_GOSSIP_ROUNDS] = gossip_rounds
    return p


@njit(cache=True)
def end_of_episode(cond, grid, pos, rewards, dx, live, params, agreed, mix):
    n = rewards.shape[0]
    if cond == DGAPS:
        agreed[:] = rewards
        return True, False, 0
    if cond == DGAPS_MEAN or cond == CENTRAL:
        agreed[:] = dx
        return True, False, 0
    raise NotImplementedError("condition not in the engine yet")
