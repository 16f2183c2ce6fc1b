"""The statistics of docs/model.md, "Measurements", as the seed reports them.

Core objects: ``mean_se`` (mean and standard error of the mean),
``curve_band`` (per-episode mean and standard error of smoothed curves over
runs), ``learning_speed`` (first episode whose smoothed dx exceeds 90% of
the run's own maximum smoothed dx), ``Kruskal`` / ``kruskal`` (the
Kruskal-Wallis test over groups, printed as ``chi2(df, n) = H, p``) and
``format_p``.
"""

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from coordinator.results import WINDOW, smoothed

SPEED_FRACTION = 0.9
"""The speed of learning is the first episode past this fraction of the run's maximum."""


def mean_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (sample standard deviation / sqrt(n)); s.e. 0 for one value."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("mean_se of no values")
    if v.size == 1:
        return float(v[0]), 0.0
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size))


def curve_band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and standard error of a runs x episodes array (s.e. 0 for one run)."""
    c = np.asarray(curves, dtype=np.float64)
    if c.shape[0] == 1:
        return c[0].copy(), np.zeros(c.shape[1])
    return c.mean(axis=0), c.std(axis=0, ddof=1) / math.sqrt(c.shape[0])


def learning_speed(dx: Sequence[float], window: int = WINDOW) -> int:
    """First episode at which smoothed dx exceeds 90% of the run's maximum smoothed dx.

    A run whose maximum smoothed dx is not positive never exceeds 90% of it;
    its speed is then the episode of that maximum (it is as good as it gets).
    """
    s = smoothed(np.asarray(dx, dtype=np.float64), window)
    top = float(s.max())
    if top <= 0.0:
        return int(np.argmax(s))
    return int(np.argmax(s > SPEED_FRACTION * top))


def format_p(p: float) -> str:
    """p as the seed writes it: 'p < 1e-6' below 1e-4, else 'p = 0.0002' (two significant digits)."""
    if math.isnan(p):
        return "p undefined"
    if p < 1e-4:
        return f"p < 1e-{math.floor(-math.log10(p))}" if p > 0 else "p < 1e-300"
    return f"p = {p:.2g}" if p < 0.1 else f"p = {p:.2f}"


@dataclass(frozen=True, slots=True)
class Kruskal:
    """A Kruskal-Wallis test over groups of one measure."""

    h: float
    """The H statistic (chi-squared distributed under the null); nan when all values tie."""
    p: float
    """Its p-value; nan when all values tie."""
    df: int
    """Degrees of freedom: groups - 1."""
    n: int
    """Observations in all groups together."""

    @property
    def text(self) -> str:
        if math.isnan(self.h):
            return f"chi2({self.df}, {self.n}) undefined: every value is the same"
        return f"chi2({self.df}, {self.n}) = {self.h:.2f}, {format_p(self.p)}"


def kruskal(groups: Mapping[str, Sequence[float]]) -> Kruskal:
    """scipy.stats.kruskal over the groups (at least two, none empty)."""
    values = [np.asarray(v, dtype=np.float64) for v in groups.values()]
    if len(values) < 2:
        raise ValueError(f"Kruskal-Wallis needs at least two groups, got {len(values)}")
    empty = [name for name, v in zip(groups, values) if v.size == 0]
    if empty:
        raise ValueError(f"Kruskal-Wallis group {empty[0]!r} is empty")
    n = sum(v.size for v in values)
    pooled = np.concatenate(values)
    if np.all(pooled == pooled[0]):
        return Kruskal(math.nan, math.nan, len(values) - 1, n)
    h, p = stats.kruskal(*values)
    return Kruskal(float(h), float(p), len(values) - 1, n)
