"""The report of an experiment: learning curves, speed of learning, test trials, the thesis's numbers beside ours.

Core objects: ``ConditionData`` / ``load_condition`` (one condition's runs
from its run directory), ``curve_figure`` and ``speed_figure`` (PNG files,
matplotlib's Agg canvas, no pyplot state), ``scenario_statistics`` (the
numbers of one scenario) and ``write_report`` (DIR/report.md,
DIR/statistics.json and the figures).

Layout written into DIR (the experiment's output folder):
- ``<scenario>-curves.png``: smoothed dx (100-episode window), mean with a
  standard-error band over runs, one line per condition;
- ``<scenario>-speed.png``: box plot of the speed of learning per condition;
- ``<scenario>-frontier.png``: final dx, speed and non-gait count against the
  bytes each condition put on the wire per module per episode, when the runs
  counted them (``coordinator.analysis.frontier``);
- ``statistics.json``: every number of the report;
- ``report.md``: the above tied together, with the thesis's numbers beside ours.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from coordinator import results
from coordinator.analysis import frontier
from protocol import files
from coordinator.analysis.statistics import curve_band, kruskal, learning_speed, mean_se, posthoc
from scenarios.experiment import EXPERIMENT_DIR, Experiment
from scenarios.loader import shown_source

PLOT_POINTS = 1000
"""Curves are downsampled to at most this many points per line."""


@dataclass(frozen=True, slots=True)
class ConditionData:
    """One condition of one scenario: its runs' curves and test trials."""

    label: str
    """The condition's label."""
    dx: np.ndarray
    """runs x episodes centre-of-mass displacement."""
    evaluation: dict | None
    """Its evaluation.json, when evaluated."""
    wire: np.ndarray | None = None
    """runs x 2: bytes per module per episode, and with parameter deltas (``frontier.run_bytes``), when counted."""


def load_condition(path: Path, label: str, runs: list[int], modules: int = 1) -> ConditionData:
    dx = np.stack([results.read_metrics(results.run_dir(path, r) / "metrics.csv")["dx"].astype(np.float64)
                   for r in runs])
    ev_path = path / results.EVALUATION_FILE
    evaluation = json.loads(ev_path.read_text()) if ev_path.is_file() else None
    return ConditionData(label, dx, evaluation, frontier.run_bytes(path, runs, modules))


def _save(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    tmp.replace(path)


def curve_figure(conditions: list[ConditionData], title: str, path: Path) -> None:
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for c in conditions:
        mean, se = curve_band(np.stack([results.smoothed(d) for d in c.dx]))
        step = max(1, len(mean) // PLOT_POINTS)
        x = np.arange(len(mean))[::step]
        line, = ax.plot(x, mean[::step], label=f"{c.label} ({c.dx.shape[0]} runs)", lw=1.4)
        ax.fill_between(x, (mean - se)[::step], (mean + se)[::step], color=line.get_color(), alpha=0.25, lw=0)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"dx, smoothed over {results.WINDOW} episodes (cells)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    _save(fig, path)


def speed_figure(speeds: dict[str, list[int]], title: str, path: Path) -> None:
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    labels = list(speeds)
    ax.boxplot([speeds[k] for k in labels])
    ax.set_xticks(range(1, len(labels) + 1), labels)
    for i, k in enumerate(labels, start=1):  # the runs themselves, jittered a little
        jitter = np.linspace(-0.08, 0.08, len(speeds[k])) if len(speeds[k]) > 1 else [0.0]
        ax.plot(np.full(len(speeds[k]), i) + jitter, speeds[k], "o", ms=3, alpha=0.6, color="k")
    ax.set_ylabel("first episode with smoothed dx > 90% of the run's max")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    _save(fig, path)


def scenario_statistics(conditions: list[ConditionData]) -> dict:
    """Per condition: speeds, final smoothed dx, non-gait counts; and the Kruskal-Wallis test on speed."""
    per = {}
    for c in conditions:
        speeds = [learning_speed(d) for d in c.dx]
        final = [float(results.smoothed(d)[-1]) for d in c.dx]
        entry = {
            "runs": int(c.dx.shape[0]),
            "episodes": int(c.dx.shape[1]),
            "speed": speeds,
            "speed_mean_se": mean_se(speeds),
            "speed_median": float(np.median(speeds)),
            "final_smoothed_dx": final,
            "final_smoothed_dx_mean_se": mean_se(final),
        }
        if c.evaluation is not None:
            stuck = [p["stuck"] for p in c.evaluation["policies"]]
            entry.update(trials=c.evaluation["trials"], non_gait=stuck, non_gait_mean_se=mean_se(stuck))
        if c.wire is not None:
            entry.update(bytes_per_module_episode=c.wire[:, 0].tolist(),
                         bytes_mean_se=mean_se(c.wire[:, 0].tolist()),
                         delta_bytes_mean_se=mean_se(c.wire[:, 1].tolist()))
        per[c.label] = entry
    out = {"conditions": per}
    counted = [e for e in per.values() if "bytes_mean_se" in e]
    if len(counted) == len(per) and any(e["bytes_mean_se"][0] > 0 for e in counted):
        front = frontier.pareto([e["bytes_mean_se"][0] for e in counted],
                                [e["final_smoothed_dx_mean_se"][0] for e in counted])
        for e, on in zip(counted, front):
            e["pareto"] = on
    if len(conditions) >= 2:
        speeds = {label: e["speed"] for label, e in per.items()}
        k = kruskal(speeds)
        out["kruskal_speed"] = {"h": k.h, "p": k.p, "df": k.df, "n": k.n, "text": k.text}
        out["posthoc_speed"] = [{"a": q.a, "b": q.b, "u": q.u, "p": q.p, "p_holm": q.p_holm, "text": q.text}
                                for q in posthoc(speeds)]
    return out


def _pm(pair) -> str:
    return f"{pair[0]:.1f} ± {pair[1]:.1f}"


def _bytes(e: dict) -> str:
    """Bytes per module per episode; where parameter deltas would send fewer, those beside."""
    full, delta = e["bytes_mean_se"][0], e["delta_bytes_mean_se"][0]
    return f"{full:,.0f}" + (f" (as deltas {delta:,.0f})" if delta < full else "")


def _scenario_section(exp: Experiment, name: str, stats: dict) -> list[str]:
    ref = exp.references.get(name)
    lines = [f"## {name}" + (f" (the thesis: figure {ref.figure})" if ref and ref.figure else ""), ""]
    lines += [f"![learning curves]({name}-curves.png)", "", f"![speed of learning]({name}-speed.png)", ""]
    bytes_counted = all("pareto" in e for e in stats["conditions"].values())
    if bytes_counted:
        lines += [f"![bytes against learning]({name}-frontier.png)", ""]
    if "kruskal_speed" in stats:
        ours = stats["kruskal_speed"]["text"]
        thesis_text = ref.kruskal if ref and ref.kruskal else "not reported"
        lines += [f"Speed of learning, Kruskal-Wallis across the conditions: **ours {ours}**; the thesis {thesis_text}.", ""]
        lines += ["Post hoc, every pair (two-sided Mann-Whitney U on the speeds, Holm-adjusted): "
                  + "; ".join(q["text"] for q in stats["posthoc_speed"]) + ".", ""]
    extra = " | bytes per module per episode | on the front |" if bytes_counted else " |"
    lines += [
        "| condition | runs x episodes | final smoothed dx | speed of learning: median (mean ± s.e.) "
        "| non-gait of trials, ours | non-gait of 10, the thesis" + extra,
        "|---|---|---|---|---|---|" + ("---|---|" if bytes_counted else ""),
    ]
    for label, e in stats["conditions"].items():
        ng = f"{_pm(e['non_gait_mean_se'])} of {e['trials']}" if "non_gait" in e else "not evaluated"
        thesis_ng = ref.non_gait.get(label, "—") if ref else "—"
        more = (f" | {_bytes(e)} | {'yes' if e['pareto'] else ''} |" if bytes_counted else " |")
        lines.append(
            f"| {label} | {e['runs']} x {e['episodes']} | {e['final_smoothed_dx_mean_se'][0]:.2f} ± "
            f"{e['final_smoothed_dx_mean_se'][1]:.2f} | {e['speed_median']:.0f} ({_pm(e['speed_mean_se'])}) "
            f"| {ng} | {thesis_ng}" + more
        )
    lines.append("")
    return lines


def _frontier_rows(stats: dict) -> list[dict]:
    return [{"label": label, "bytes": e["bytes_mean_se"][0], "dx": e["final_smoothed_dx_mean_se"],
             "speed": e["speed_median"], "non_gait": e.get("non_gait_mean_se"), "front": e["pareto"]}
            for label, e in stats["conditions"].items()]


def write_report(out: Path, exp: Experiment, dirs: dict[tuple[str, str], Path], runs: list[int],
                 wall_s: float, *, seed: int, trials: int) -> Path:
    """Figures, statistics.json and report.md for the experiment's runs in dirs[(scenario, label)].

    seed and trials: what the runs and test trials used (--seed, --trials), not the file's defaults."""
    all_stats = {}
    body = []
    for scenario in exp.scenarios:
        name = scenario.scenario.name
        conds = [load_condition(dirs[name, c.label], c.label, runs, scenario.robot.modules) for c in exp.conditions]
        episodes = conds[0].dx.shape[1]
        title = f"{exp.name}: {name}, {len(runs)} run(s) x {episodes} episodes, mean ± s.e."
        curve_figure(conds, title, out / f"{name}-curves.png")
        stats = scenario_statistics(conds)
        speed_figure({label: e["speed"] for label, e in stats["conditions"].items()},
                     f"{exp.name}: {name}, speed of learning", out / f"{name}-speed.png")
        if all("pareto" in e for e in stats["conditions"].values()):
            frontier.frontier_figure(_frontier_rows(stats), f"{exp.name}: {name}, {len(runs)} run(s) x {episodes} "
                                     "episodes, what a byte buys", out / f"{name}-frontier.png", _save)
        all_stats[name] = stats
        body += _scenario_section(exp, name, stats)
    files.atomic_write_bytes(out / "statistics.json", (json.dumps(all_stats, indent=2) + "\n").encode())
    head = [
        f"# Experiment {exp.name}",
        "",
        exp.description,
        "",
        f"From `{shown_source(exp.source, EXPERIMENT_DIR)}`: {len(runs)} run(s) per condition, seed {seed}, {trials} test trial(s) per "
        f"learned policy; the thesis used 10 runs of 100,000 episodes and 10 trials. Last invocation's wall "
        f"time {wall_s:.0f} s.",
        "",
        f"- Learning curves: dx per episode smoothed over {results.WINDOW} episodes, mean and standard error over runs.",
        "- Speed of learning: per run, the first episode at which smoothed dx exceeds 90% of that run's own "
        "maximum smoothed dx (no downsampling); Kruskal-Wallis across conditions, printed as chi2(df, n) = H, p.",
        "- Non-gait: test trials from the initial configuration with no learning, final beta, 2T steps; stuck when "
        "dx over steps T..2T is below 1 cell; mean ± s.e. over policies of the count per policy.",
        "",
    ]
    path = out / "report.md"
    files.atomic_write_bytes(path, "\n".join(head + body).encode())
    return path
