"""The shape of learned gaits: how compact the robot stays while it walks (the thesis's figure 5-7 claim).

Core objects: ``frame_shape`` (one configuration's bounding-box aspect ratio
and layer count), ``TrialShape`` / ``trial_shape`` (a test trial's shape over
its second half), ``PolicyShape`` / ``policy_shape`` (a learned policy's
trials), ``shape_of_dir`` (every policy of a run directory), ``compare``
(the tests between conditions), ``shape_figure`` (box plots, PNG) and
``shape_study`` (several run directories, one condition each, compared
pairwise and written to shape.json and shape.png: the whole of ``dgaps
shape``).

The measures, on each frame (every step) of a test trial as ``dgaps
evaluate`` plays it (same streams, so trial k here is trial k there):
- aspect ratio: bounding-box width / height, in cells. The initial 3 x 5
  rectangle of 15 modules has 0.6, a two-layer thread of 15 modules about 4;
- layers: the number of distinct rows the modules occupy (its height).
A trial's shape is the mean over steps T..2T, the same second half that
decides whether it is a gait. Only gait trials (not stuck) count: the thesis's
claim is about "acceptable gait policies". A policy's shape is the mean over
its gait trials; a policy with none has no shape. The thesis's claim,
"agreement gaits stay blobby, central's unfold into a two-layer thread", is
tested per policy with a two-sided Mann-Whitney U test (scipy) on the aspect
ratio and on the layer count, and with the share of gait trials that are a
thread (at most ``THREAD_LAYERS`` layers on average).
"""

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from coordinator.analysis.errors import AnalysisError
from coordinator.analysis.evaluation import STUCK_BELOW, open_run_dir, play_trial
from coordinator.analysis.statistics import format_p

THREAD_LAYERS = 2.5
"""A gait trial whose mean layer count is at most this is a (two-layer) thread."""


def frame_shape(cells: np.ndarray) -> tuple[float, int]:
    """(bounding-box width / height, rows occupied) of one configuration (N x 2 lattice cells)."""
    x, y = cells[:, 0], cells[:, 1]
    width = int(x.max() - x.min()) + 1
    height = int(y.max() - y.min()) + 1
    return width / height, len(np.unique(y))


@dataclass(frozen=True, slots=True)
class TrialShape:
    """One test trial's shape over its second half."""

    aspect: float
    """Mean bounding-box aspect ratio (width / height) over steps T..2T."""
    layers: float
    """Mean number of occupied rows over steps T..2T."""
    gait: bool
    """Whether the trial is a gait (second-half dx at least STUCK_BELOW)."""


def trial_shape(scenario, theta: np.ndarray, *, seed: int, run: int, trial: int) -> TrialShape:
    steps = scenario.episode.steps
    _, frames = play_trial(scenario, theta, seed=seed, run=run, trial=trial, every=1)
    half = frames[steps:]
    shapes = np.array([frame_shape(f) for f in half], dtype=np.float64)
    dx = float(frames[-1, :, 0].mean() - frames[steps, :, 0].mean())
    return TrialShape(float(shapes[:, 0].mean()), float(shapes[:, 1].mean()), dx >= STUCK_BELOW)


@dataclass(frozen=True, slots=True)
class PolicyShape:
    """A learned policy's trials."""

    run: int
    """The learning run it came from."""
    trials: tuple[TrialShape, ...]
    """Its test trials."""

    @property
    def gaits(self) -> tuple[TrialShape, ...]:
        return tuple(t for t in self.trials if t.gait)

    @property
    def aspect(self) -> float | None:
        """Mean aspect ratio over its gait trials (None: no gait trial)."""
        return float(np.mean([t.aspect for t in self.gaits])) if self.gaits else None

    @property
    def layers(self) -> float | None:
        """Mean layer count over its gait trials (None: no gait trial)."""
        return float(np.mean([t.layers for t in self.gaits])) if self.gaits else None


def policy_shape(scenario, theta: np.ndarray, *, seed: int, run: int, trials: int) -> PolicyShape:
    return PolicyShape(run, tuple(trial_shape(scenario, theta, seed=seed, run=run, trial=k) for k in range(trials)))


def shape_of_dir(path: Path, trials: int = 10, runs: list[int] | None = None) -> list[PolicyShape]:
    """The shape of every finished run's policy in a run directory (trials from the runs' own seed)."""
    rd = open_run_dir(path)
    chosen = list(rd.runs) if runs is None else sorted(runs)
    return [policy_shape(rd.scenario, rd.theta(r), seed=rd.seed, run=r, trials=trials) for r in chosen]


def summary(policies: list[PolicyShape]) -> dict:
    """One condition's numbers: per-policy shapes, medians, the thread share of its gait trials."""
    aspect = [p.aspect for p in policies if p.aspect is not None]
    layers = [p.layers for p in policies if p.layers is not None]
    gaits = [t for p in policies for t in p.gaits]
    return {
        "policies": len(policies),
        "policies_with_a_gait": len(aspect),
        "gait_trials": len(gaits),
        "trials": sum(len(p.trials) for p in policies),
        "aspect": aspect,
        "layers": layers,
        "aspect_median": float(np.median(aspect)) if aspect else None,
        "layers_median": float(np.median(layers)) if layers else None,
        "thread_share": sum(t.layers <= THREAD_LAYERS for t in gaits) / len(gaits) if gaits else None,
    }


def compare(a: dict, b: dict) -> dict:
    """Two-sided Mann-Whitney U tests of two conditions' per-policy aspect ratios and layer counts."""
    out = {}
    for measure in ("aspect", "layers"):
        x, y = a[measure], b[measure]
        if len(x) < 1 or len(y) < 1 or len(set(x) | set(y)) < 2:
            out[measure] = {"text": "not testable (too few policies with a gait, or all equal)"}
            continue
        u, p = stats.mannwhitneyu(x, y, alternative="two-sided")
        out[measure] = {"u": float(u), "p": float(p), "n": [len(x), len(y)],
                        "text": f"U = {u:.1f}, n = {len(x)} and {len(y)}, {format_p(p)}"}
    return out


def shape_figure(shapes: dict[str, dict], title: str, path: Path) -> None:
    """Box plots of the per-policy aspect ratio and layer count, one box per condition."""
    fig = Figure(figsize=(8.0, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    labels = list(shapes)
    for ax, measure, name in ((axes[0], "aspect", "bounding box width / height"),
                              (axes[1], "layers", "rows occupied")):
        data = [shapes[k][measure] or [np.nan] for k in labels]
        ax.boxplot(data)
        for i, d in enumerate(data, start=1):
            jitter = np.linspace(-0.08, 0.08, len(d)) if len(d) > 1 else [0.0]
            ax.plot(np.full(len(d), i) + jitter, d, "o", ms=3, alpha=0.6, color="k")
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, fontsize=8)
        ax.set_ylabel(f"{name}, gait trials' second half", fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title, fontsize=9)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def shape_study(dirs: list[Path], trials: int, out: Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """(condition label -> its summary, "a vs b" -> their tests) of run directories labelled by their folder
    names, written to out/shape.json with the box plots in out/shape.png."""
    from protocol import files

    labels = [d.name for d in dirs]
    if len(set(labels)) != len(labels):
        raise AnalysisError(f"two DIRs share the folder name {labels!r}; each names a condition")
    shapes = {label: summary(shape_of_dir(d, trials=trials)) for label, d in zip(labels, dirs)}
    tests = {f"{a} vs {b}": compare(shapes[a], shapes[b]) for a, b in itertools.combinations(labels, 2)}
    out.mkdir(parents=True, exist_ok=True)
    files.atomic_write_bytes(out / "shape.json", (json.dumps(
        {"dirs": {label: str(d) for label, d in zip(labels, dirs)}, "trials": trials,
         "conditions": shapes, "tests": tests}, indent=2) + "\n").encode())
    shape_figure(shapes, f"gait shape, {trials} test trials per policy (medians over gait trials per policy)",
                 out / "shape.png")
    return shapes, tests
