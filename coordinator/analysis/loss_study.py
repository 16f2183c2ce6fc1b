"""Learning under heavy message loss: final dx, rounds and agreement against the loss rate, the loss-free run beside.

Core objects: ``LossPoint`` (one run's figures), ``exchange_figures`` (them,
from a run's dx, rounds and agreed rewards), ``lossy_point`` (a run with
loss and duplication in the in-memory stack), ``lossless_point`` (the same
seed without them, from the engine), ``loss_study`` (every condition x seed x
rate, each point kept in its own file as it is done), ``within`` (the
bound), ``study_table``, ``study_figure`` (the PNG) and ``write_study``
(the study of ``dgaps faults --loss-study``: its points, loss-study.json and
loss-study.png in one directory).

Each point is written to ``DIR/points/`` when it is done, with a digest of
the settings (scenario, time-outs), so an interrupted study, or several
studies over parts of the same grid run side by side into the same DIR,
lose nothing: a later study with the same settings takes the points that are
there and runs only the others, and its table and plot show every point of
these settings the directory holds (other seeds and rates included). A
point file of other settings is an error.

A lossy run is ``coordinator.simulation.memory_stack.MemoryStack``: the
coordinator's core and the real module nodes, learners and exchange cores,
every message encoded, virtual time, and the zenoh runtime's impairment
model (each module's sends to other modules through
``protocol.impairment.Impairment`` on its own impairment stream), so a lost
share closes its round at the round time-out as over zenoh, without waiting
for it in real time. The loss-free run of a seed is the local engine's,
which the in-memory stack without impairment equals bit for bit (dx, rounds,
theta and the agreed rewards; ``tests/test_loss_study.py``).

Per run: the final smoothed dx (``results.smoothed``, 100 episodes), the mean
exchange rounds per episode, the disagreement (largest minus smallest
reward the modules learned from, per episode, averaged) and the agreement
error (mean over modules and episodes of |reward learned from - the robot's
dx|; neighbour averaging converges to a degree-weighted mean, so the
loss-free run's error is not 0).
"""

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.analysis.errors import AnalysisError
from protocol import files

WITHIN = 0.10
"""A lossy run's final smoothed dx is within this share of the loss-free run's (the bound the study checks per random seed)."""
STUDY_FILE = "loss-study.json"
STUDY_PLOT = "loss-study.png"


@dataclass(frozen=True, slots=True)
class LossPoint:
    """One run of a loss study."""

    condition: str
    """Learning condition."""
    seed: int
    """Root seed (the loss-free run of the same seed is its reference)."""
    loss: float
    """Probability that a module-to-module message is dropped."""
    duplicate: float
    """Probability that one is delivered twice."""
    final_dx: float
    """Smoothed dx of the last episode."""
    rounds: float
    """Exchange rounds per episode, mean."""
    disagreement: float
    """Largest minus smallest reward learned from, per episode, mean."""
    error: float
    """|reward learned from - dx|, mean over modules and episodes."""
    dropped: int
    """Messages the impairment dropped, all modules."""
    wall_s: float
    """Seconds the run took."""


def exchange_figures(dx: np.ndarray, rounds: np.ndarray, agreed: np.ndarray) -> dict:
    """final_dx, rounds, disagreement and error of a run (agreed: episodes x N rewards learned from)."""
    return {"final_dx": float(results.smoothed(dx)[-1]), "rounds": float(np.mean(rounds)),
            "disagreement": float(np.mean(agreed.max(axis=1) - agreed.min(axis=1))),
            "error": float(np.mean(np.abs(agreed - dx[:, None])))}


def lossless_point(scenario, condition: str, seed: int) -> LossPoint:
    """The loss-free run of `seed`, from the engine."""
    from coordinator.engine.local import run_local

    t0 = time.perf_counter()
    r = run_local(scenario, condition, seed=seed, record_actions=True)
    return LossPoint(condition, seed, 0.0, 0.0, **exchange_figures(r.dx, r.rounds, r.agreed), dropped=0,
                     wall_s=round(time.perf_counter() - t0, 1))


def lossy_point(scenario, condition: str, seed: int, loss: float, duplicate: float, timing, reply_timeout: float,
                progress=None) -> LossPoint:
    """One run with `loss` and `duplicate` in the in-memory stack; progress: a Progress fed each episode's dx."""
    from coordinator.core.coordinator_core import CoordinatorConfig
    from coordinator.simulation.memory_stack import MemoryStack
    from scenarios.loader import replace

    s = replace(scenario, "faults", loss=loss, duplicate=duplicate)
    cfg = CoordinatorConfig(run_id=f"loss-{seed}", scenario=s, condition=condition, seed=seed, run=0,
                            reply_timeout=reply_timeout, clock=timing)
    stack = MemoryStack(cfg, seed=seed)
    seen = 0

    def report() -> bool:
        nonlocal seen
        if progress is not None and len(stack.rows) > seen:
            progress.episodes([r.dx for r in stack.rows[seen:]])
            seen = len(stack.rows)
        return stack.core.done

    t0 = time.perf_counter()
    stack.run_until(report)
    r = stack.result()
    agreed = np.array([[stack.agreed[(e, i)] for i in range(stack.n)] for e in range(len(r.dx))])
    return LossPoint(condition, seed, loss, duplicate, **exchange_figures(r.dx, r.rounds, agreed),
                     dropped=sum(im.dropped for im in stack.impairment.values()),
                     wall_s=round(time.perf_counter() - t0, 1))


class SettingsDiffer(AnalysisError):
    """A point file in the study's directory was made with other settings."""


def settings_digest(scenario, timing, reply_timeout: float) -> str:
    """What a point depends on besides its condition, seed and impairment (the frozen dataclasses' repr)."""
    return hashlib.sha256(repr((scenario, timing, float(reply_timeout))).encode()).hexdigest()[:16]


def _point_file(points_dir: Path, condition: str, seed: int, loss: float, duplicate: float) -> Path:
    return points_dir / f"{condition}-seed{seed}-loss{loss:g}-dup{duplicate:g}.json"


def _kept(path: Path, digest: str) -> LossPoint | None:
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
        point = LossPoint(**doc["point"])
    except (ValueError, KeyError, TypeError):
        return None  # torn or foreign: run it again
    if doc.get("settings") != digest:
        raise SettingsDiffer(f"{path} was made with other settings (digest {doc.get('settings')}, "
                             f"these are {digest}): use another --out")
    return point


def loss_study(scenario, conditions, seeds, rates, duplicate: float, timing, reply_timeout: float, points_dir: Path,
               progress=None, say=lambda text: None) -> list[LossPoint]:
    """Every condition x seed: the loss-free run, then one run per loss rate (each with `duplicate`).

    Points already in points_dir with these settings are taken as they are; new ones are written there."""
    digest = settings_digest(scenario, timing, reply_timeout)
    points_dir.mkdir(parents=True, exist_ok=True)

    def point(condition, seed, loss, dup, run) -> LossPoint:
        path = _point_file(points_dir, condition, seed, loss, dup)
        kept = _kept(path, digest)
        if kept is not None:
            if progress is not None and loss:
                progress.update(scenario.episode.episodes)
            return kept
        p = run()
        files.atomic_write_bytes(path, (json.dumps({"settings": digest, "point": asdict(p)}) + "\n").encode())
        return p

    points = []
    for condition in conditions:
        for seed in seeds:
            clean = point(condition, seed, 0.0, 0.0, lambda: lossless_point(scenario, condition, seed))
            points.append(clean)
            for loss in rates:
                p = point(condition, seed, loss, duplicate, lambda: lossy_point(
                    scenario, condition, seed, loss, duplicate, timing, reply_timeout, progress))
                points.append(p)
                say(f"{condition}, seed {seed}, loss {loss:.0%}: final smoothed dx {p.final_dx:.3f} "
                    f"(loss-free {clean.final_dx:.3f}), {p.rounds:.1f} rounds, {p.wall_s:.0f} s")
    others = [_kept(path, digest) for path in sorted(points_dir.glob("*.json"))]
    points += [p for p in others if p is not None and p not in points]
    clean = _clean_of(points)
    return sorted((p for p in points if (p.condition, p.seed) in clean), key=lambda p: (p.condition, p.seed, p.loss))


def within(point: LossPoint, clean: LossPoint) -> bool:
    """Whether point's final smoothed dx is within WITHIN of the loss-free run's."""
    return abs(point.final_dx - clean.final_dx) <= WITHIN * abs(clean.final_dx)


def _clean_of(points: list[LossPoint]) -> dict[tuple[str, int], LossPoint]:
    return {(p.condition, p.seed): p for p in points if p.loss == 0 and p.duplicate == 0}


def study_table(points: list[LossPoint]) -> str:
    """A row per run: its figures, the loss-free run's final dx and whether it is within the bound."""
    clean = _clean_of(points)
    head = ("condition", "seed", "loss", "dup", "final dx", "loss-free", "within 10%", "rounds", "disagreement",
            "error", "dropped", "wall s")
    body = []
    for p in points:
        c = clean[(p.condition, p.seed)]
        body.append((p.condition, str(p.seed), f"{p.loss:.0%}", f"{p.duplicate:.0%}", f"{p.final_dx:.3f}",
                     f"{c.final_dx:.3f}", "-" if p is c else ("yes" if within(p, c) else "no"), f"{p.rounds:.1f}",
                     f"{p.disagreement:.4f}", f"{p.error:.4f}", str(p.dropped), f"{p.wall_s:.0f}"))
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(x.ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:]])


def study_figure(points: list[LossPoint], title: str, path: Path) -> None:
    """Final smoothed dx (each seed, and the mean), rounds and disagreement against the loss rate; a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    panels = (("final_dx", f"final dx, smoothed over {results.WINDOW} episodes"), ("rounds", "rounds per episode"),
              ("disagreement", "disagreement (max - min learned reward)"))
    for condition in dict.fromkeys(p.condition for p in points):
        mine = [p for p in points if p.condition == condition]
        rates = sorted({p.loss for p in mine})
        for ax, (field, label) in zip(axes, panels):
            mean = [np.mean([getattr(p, field) for p in mine if p.loss == r]) for r in rates]
            line, = ax.plot([100 * r for r in rates], mean, marker="o", lw=1.6, label=f"{condition}, mean")
            ax.scatter([100 * p.loss for p in mine], [getattr(p, field) for p in mine], s=12, alpha=0.5,
                       color=line.get_color())
            ax.set_xlabel("loss (%), each lossy point with its duplication")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    for p in _clean_of(points).values():
        band = WITHIN * abs(p.final_dx)
        axes[0].errorbar([-1.5], [p.final_dx], yerr=[[band], [band]], fmt="none", ecolor="grey", alpha=0.4, lw=1)
    axes[0].legend(fontsize=8, loc="best", title="dots: seeds; grey at 0: loss-free +-10 %", title_fontsize=7)
    fig.suptitle(title, fontsize=10)
    FigureCanvasAgg(fig)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def as_json(points: list[LossPoint]) -> list[dict]:
    return [asdict(p) for p in points]


def write_study(scenario, conditions, seeds, rates, duplicate: float, timing, reply_timeout: float, out: Path,
                progress=None, say=lambda text: None) -> tuple[list[LossPoint], Path, Path]:
    """The study into out (points in out/points/), its rows as out/loss-study.json and its plot as
    out/loss-study.png; returns (the points, the JSON's path, the plot's path)."""
    points = loss_study(scenario, conditions, seeds, rates, duplicate, timing, reply_timeout, out / "points",
                        progress, say)
    rows = out / STUDY_FILE
    files.atomic_write_bytes(rows, (json.dumps(as_json(points), indent=2) + "\n").encode())
    png = out / STUDY_PLOT
    study_figure(points, f"{scenario.scenario.name}: {scenario.robot.modules} modules, T = {scenario.episode.steps}, "
                         f"{scenario.episode.episodes} episodes, duplication {duplicate:.0%} with every loss", png)
    return points, rows, png
