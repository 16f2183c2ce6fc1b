"""The statistics of docs/explanation/model.md, "Measurements", as the thesis reports them.

Core objects: ``mean_se`` (mean and standard error of the mean),
``curve_band`` (per-episode mean and standard error of smoothed curves over
runs), ``learning_speed`` (first episode whose smoothed dx exceeds 90% of
the run's own maximum smoothed dx), ``Kruskal`` / ``kruskal`` (the
Kruskal-Wallis test over groups, printed as ``chi2(df, n) = H, p``) and
``format_p``, and ``posthoc`` (pairwise two-sided Mann-Whitney U tests after a
Kruskal-Wallis test, Holm-adjusted).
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
    """p as the thesis writes it: 'p < 1e-6' below 1e-4, else 'p = 0.0002' (two significant digits)."""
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


@dataclass(frozen=True, slots=True)
class Pairwise:
    """One pair of groups after a Kruskal-Wallis test."""

    a: str
    b: str
    u: float
    """Mann-Whitney U of group a against group b."""
    p: float
    """Two-sided p, unadjusted."""
    p_holm: float
    """p after Holm's step-down adjustment over all pairs."""

    @property
    def text(self) -> str:
        return f"{self.a} vs {self.b}: U = {self.u:.1f}, {format_p(self.p_holm)} (Holm)"


def posthoc(groups: Mapping[str, Sequence[float]]) -> list[Pairwise]:
    """Every pair's two-sided Mann-Whitney U test (scipy), p adjusted by Holm's method over the pairs."""
    names = list(groups)
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    raw = []
    for a, b in pairs:
        x, y = np.asarray(groups[a], dtype=np.float64), np.asarray(groups[b], dtype=np.float64)
        if np.all(np.concatenate([x, y]) == x[0]):  # all tied: U is half of all pairs, no evidence
            raw.append((x.size * y.size / 2.0, 1.0))
            continue
        r = stats.mannwhitneyu(x, y, alternative="two-sided")
        raw.append((float(r.statistic), float(r.pvalue)))
    # Holm: the k-th smallest p (from 0) times (m - k), kept monotone, at most 1.
    order = sorted(range(len(raw)), key=lambda i: raw[i][1])
    adjusted, running = [0.0] * len(raw), 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (len(raw) - k) * raw[i][1]))
        adjusted[i] = running
    return [Pairwise(a, b, u, p, q) for (a, b), (u, p), q in zip(pairs, raw, adjusted)]
