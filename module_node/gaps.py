"""GAPS: policy-gradient learning with a Boltzmann table policy (docs/explanation/model.md, "The learner").

Core objects: ``policy`` (the Boltzmann table), ``sample`` (the one-uniform
sampling rule), ``gaps_update`` (the once-per-episode update from counters)
and ``Schedule`` (the linear alpha/beta schedules). The compiled kernels
``policy_row``, ``sample_row`` and ``update_row`` (with ``update_row_with``,
its second half, for a caller that has the row's policy already) are the
single copies used by the fast engine and by every module process.
"""

import math
from dataclasses import dataclass

import numpy as np
from protocol.jit import njit


@njit(leaf=True, plain=True)
def policy_row(theta_row, beta, out):
    """pi(o, .) into out: exp(beta * theta) normalised, row maximum subtracted.

    Arrays, or (run as plain Python) lists of floats, which plain Python reads several times faster."""
    n = len(theta_row)
    m = theta_row[0]
    for a in range(1, n):
        if theta_row[a] > m:
            m = theta_row[a]
    total = 0.0
    for a in range(n):
        out[a] = math.exp(beta * (theta_row[a] - m))  # libm's exp, compiled or not (numpy's may differ by an ulp)
        total += out[a]
    for a in range(n):
        out[a] /= total


@njit(leaf=True, plain=True)
def sample_row(probs, u):
    """The first a with u < cumsum(probs)[a]; the last action if rounding leaves none (an array or a list)."""
    c = 0.0
    n = len(probs)
    for a in range(n):
        c += probs[a]
        if u < c:
            return a
    return n - 1


@njit(plain=True)
def update_row(theta_row, counts_row, step, beta, scratch):
    """theta[o,a] += step * (C[o,a] - C[o] pi(o,a)) for one row; step = alpha * R."""
    c_o = row_total(counts_row)
    if c_o == 0.0:
        return
    policy_row(theta_row, beta, scratch)
    update_row_with(theta_row, counts_row, c_o, step, scratch)


@njit(leaf=True, plain=True)
def row_total(counts_row):
    """C[o]: the row's counts summed in action order."""
    c_o = 0.0
    for a in range(counts_row.shape[0]):
        c_o += counts_row[a]
    return c_o


@njit(leaf=True, plain=True)
def update_row_with(theta_row, counts_row, c_o, step, probs):
    """update_row for a row whose total c_o = C[o] and policy pi(o, .) (this theta, this beta) are known."""
    for a in range(counts_row.shape[0]):
        theta_row[a] += step * (counts_row[a] - c_o * probs[a])


def policy(theta: np.ndarray, beta: float) -> np.ndarray:
    """The Boltzmann policy table pi (same shape as theta, rows sum to 1)."""
    z = beta * (theta - theta.max(axis=-1, keepdims=True))
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def sample(probs_row: np.ndarray, u: float) -> int:
    """The action for uniform u in [0, 1) from one policy row (docs/explanation/model.md, "The learner")."""
    return int(sample_row(np.ascontiguousarray(probs_row, dtype=np.float64), float(u)))


def gaps_update(theta: np.ndarray, counts: np.ndarray, reward: float, alpha: float, beta: float) -> np.ndarray:
    """A new theta after one GAPS update; C[o] is derived from counts (row sums)."""
    if theta.shape != counts.shape:
        raise ValueError(f"theta {theta.shape} and counts {counts.shape} differ in shape")
    new = np.array(theta, dtype=np.float64)
    step = alpha * reward
    if step == 0.0:
        return new
    scratch = np.empty(new.shape[-1])
    c = np.asarray(counts, dtype=np.float64)
    for o in np.flatnonzero(c.sum(axis=-1)):
        update_row(new[o], c[o], step, beta, scratch)
    return new


@dataclass(frozen=True, slots=True)
class Schedule:
    """A linear schedule: start at episode 0, end from episode ``decay`` on."""

    start: float
    end: float
    decay: int

    def __call__(self, episode: int) -> float:
        if self.decay <= 0:
            return self.end
        return self.start + (self.end - self.start) * min(1.0, episode / self.decay)

    def values(self, first: int, count: int) -> np.ndarray:
        """The schedule for episodes first .. first + count - 1, as an array."""
        e = np.arange(first, first + count, dtype=np.float64)
        if self.decay <= 0:
            return np.full(count, float(self.end))
        return self.start + (self.end - self.start) * np.minimum(1.0, e / self.decay)
