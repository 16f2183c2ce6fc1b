"""Reproducing the thesis's experiments: evaluate, experiment (with resume), render, statistics, bad files."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import stats

import coordinator.runs.grid as grid
from coordinator import results
from coordinator.analysis import frontier
from coordinator.cli.main import UserError, main
from coordinator.engine.local import RunResult, run_local
from coordinator.analysis.evaluation import evaluate_dir, open_run_dir, play_trial, scenario_from_settings
from coordinator.runs.summary import summarize
from coordinator.analysis.statistics import format_p, kruskal, learning_speed, mean_se, posthoc
from scenarios.experiment import ExperimentError, load_experiment, shipped_experiments
from scenarios.loader import ScenarioError, load, replace

SCENARIO = load("locomotion-15")


def write_policy_dir(out: Path, condition: str, thetas: list[np.ndarray], scenario=SCENARIO, seed: int = 0) -> Path:
    """A run directory holding the given learned policies (metrics are placeholders)."""
    for r, theta in enumerate(thetas):
        z = np.zeros(3)
        results.write_run(out, r, RunResult(dx=z, alpha=z, beta=z, moves=z.astype(int), rounds=z.astype(int), theta=theta))
    summarize(out, scenario, condition, seed, list(range(len(thetas))), 0.0, "local")
    return out


@pytest.fixture(scope="module")
def central_dir(tmp_path_factory) -> Path:
    """Two central policies trained 3000 episodes on locomotion-15."""
    out = tmp_path_factory.mktemp("central")
    s = replace(SCENARIO, "episode", episodes=3000)
    for r in range(2):
        results.write_run(out, r, run_local(s, "central", seed=0, run=r))
    summarize(out, s, "central", 0, [0, 1], 0.0, "local")
    return out


# ---------------------------------------------------------------------------
# evaluate


@pytest.mark.parametrize("condition, shape", [("dgaps", (15, 256, 9)), ("central", (256, 9))])
def test_always_nop_policy_is_non_gait_in_every_trial(tmp_path, condition, shape):
    theta = np.zeros(shape)
    theta[..., 0] = 50.0  # NOP with probability 1 - 8 e^-150
    out = write_policy_dir(tmp_path, condition, [theta, theta])
    ev = evaluate_dir(out, trials=4)
    assert [p["stuck"] for p in ev["policies"]] == [4, 4]
    assert all(d == 0.0 for p in ev["policies"] for d in p["dx"])
    assert (ev["stuck_mean"], ev["stuck_se"]) == (4.0, 0.0)
    assert json.loads((out / "evaluation.json").read_text()) == ev
    assert ev["steps"] == 100 and ev["beta"] == 3.0


def test_trained_central_policy_counts_fewer_non_gait(central_dir):
    ev = evaluate_dir(central_dir, trials=10)
    assert ev["condition"] == "central" and len(ev["policies"]) == 2
    assert ev["stuck_mean"] < 10
    assert ev["dx_second_half_mean"] > 1.0
    # Same seed, same trials; another seed, other trials.
    assert evaluate_dir(central_dir, trials=10) == ev
    other = evaluate_dir(central_dir, trials=10, seed=5)
    assert [p["dx"] for p in other["policies"]] != [p["dx"] for p in ev["policies"]]


def test_splitting_a_trial_into_frames_does_not_change_it(central_dir):
    rd = open_run_dir(central_dir)
    theta = rd.theta(0)
    t2, whole = play_trial(rd.scenario, theta, seed=0, run=0, trial=1)
    t1, fine = play_trial(rd.scenario, theta, seed=0, run=0, trial=1, every=1)
    assert t2.tolist() == [0, 50, 100] and t1.tolist() == list(range(101))
    assert np.array_equal(whole, fine[[0, 50, 100]])
    assert np.array_equal(whole[0], np.array([(i % 3, i // 3) for i in range(15)]))


def test_evaluate_command_prints_the_table(central_dir, capsys):
    assert main(["evaluate", str(central_dir), "--trials", "3"]) == 0
    text = capsys.readouterr().out
    assert "non-gait" in text and "mean ± s.e. over 2 policies" in text


def test_evaluate_on_a_folder_that_is_no_run_directory_is_one_error(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json" in err[0]


def test_settings_read_back_are_the_scenario(central_dir):
    summary = json.loads((central_dir / "summary.json").read_text())
    s = scenario_from_settings(summary["settings"], "x")
    assert s.to_dict() == replace(SCENARIO, "episode", episodes=3000).to_dict()


# ---------------------------------------------------------------------------
# experiment


TINY = """
[experiment]
name = "tiny"
scenarios = ["locomotion-15"]
runs = 2
episodes = 60
trials = 2

[[conditions]]
label = "dgaps"
condition = "dgaps"

[[conditions]]
label = "central-hot"
condition = "central"
learning = { alpha_start = 0.05 }

[reference.locomotion-15]
kruskal = "chi2(1, 20) = 9.99, p = 0.001"
non_gait = { dgaps = "10 ± 0.0" }
"""


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in sorted(out.glob("*/*/run-*/metrics.csv"))}


def test_tiny_experiment_writes_its_report_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the report names the experiment file relative to here
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    out = tmp_path / "out"
    calls = []
    real = grid.run_local_runs
    monkeypatch.setattr(grid, "run_local_runs", lambda *a, **k: (calls.append(a[3]), real(*a, **k)))
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1"]) == 0
    assert calls == [[0, 1], [0, 1]]
    for label in ("dgaps", "central-hot"):
        d = out / "locomotion-15" / label
        for f in ("metrics.csv", "summary.json", "evaluation.json", "run-0/theta.npy", "run-1/metrics.csv"):
            assert (d / f).is_file(), f
        summary = json.loads((d / "summary.json").read_text())
        assert summary["label"] == label and summary["episodes"] == 60
    assert json.loads((out / "locomotion-15" / "central-hot" / "summary.json").read_text())["settings"]["learning"][
        "alpha_start"] == 0.05
    for f in ("report.md", "statistics.json", "locomotion-15-curves.png", "locomotion-15-speed.png", "experiment.json"):
        assert (out / f).is_file(), f
    report = (out / "report.md").read_text()
    st = json.loads((out / "statistics.json").read_text())["locomotion-15"]
    assert st["kruskal_speed"]["text"] in report and "chi2(1, 20) = 9.99" in report
    assert st["kruskal_speed"]["df"] == 1 and st["kruskal_speed"]["n"] == 4
    assert st["posthoc_speed"][0]["text"] in report
    assert "| dgaps | 2 x 60 |" in report and "10 ± 0.0" in report
    assert "From `tiny.toml`:" in report and json.loads((out / "experiment.json").read_text())["source"] == "tiny.toml"
    assert len(st["conditions"]["dgaps"]["non_gait"]) == 2
    # The engine counted every run's bytes: what a byte buys, beside the curves.
    assert (out / "locomotion-15-frontier.png").is_file() and "bytes per module per episode" in report
    central = st["conditions"]["central-hot"]
    wire = np.load(out / "locomotion-15" / "central-hot" / "run-1" / results.WIRE_FILE)
    assert wire.shape == (60, 2) and central["bytes_per_module_episode"][1] == wire[:, 0].mean() / 15
    assert st["conditions"]["dgaps"]["bytes_mean_se"][0] == 0 and central["pareto"]

    # The same --out again: refused, nothing touched, unless --resume or --force.
    before = _mtimes(out)
    calls.clear()
    capsys.readouterr()
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds an experiment" in err[0] and "--resume" in err[0]
    assert calls == [] and _mtimes(out) == before
    # Everything done: nothing runs again, no run file is rewritten.
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1", "--resume"]) == 0
    assert calls == [] and _mtimes(out) == before
    # One more run per condition: only run 2 is made.
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1", "--runs", "3", "--resume"]) == 0
    assert calls == [[2], [2]]
    after = _mtimes(out)
    assert {k: after[k] for k in before} == before and len(after) == 6
    assert json.loads((out / "statistics.json").read_text())["locomotion-15"]["kruskal_speed"]["n"] == 6
    # Other settings into the same folder: one clear error, nothing run.
    capsys.readouterr()
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1", "--episodes", "50", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episode.episodes = 60, now 50" in err[0]
    assert calls == [[2], [2]]
    # --force replaces it: the old cells go, only the new runs are there.
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1", "--episodes", "50", "--force",
                 "--seed", "5", "--trials", "1"]) == 0
    assert calls == [[2], [2], [0, 1], [0, 1]] and len(_mtimes(out)) == 4
    assert json.loads((out / "locomotion-15" / "dgaps" / "summary.json").read_text())["episodes"] == 50
    assert "seed 5, 1 test trial(s) per learned policy" in (out / "report.md").read_text()  # what ran, not the file's


def test_an_unknown_condition_is_one_error_and_touches_no_out(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY.replace('condition = "central"', 'condition = "nope"', 1))
    assert main(["experiment", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "'nope'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_shipped_experiments_load():
    assert {"reward-agreement", "experience-agreement", "central-vs-agreement", "exact-mean"} <= set(shipped_experiments())
    e = load_experiment("central-vs-agreement")
    assert [s.scenario.name for s in e.scenarios] == ["locomotion-15", "locomotion-20"]
    assert [c.condition for c in e.conditions] == ["dgaps", "central", "agree-rc"]
    assert e.references["locomotion-20"].non_gait["central"] == "5 ± 1.7"
    x = load_experiment("experience-agreement")
    scaled = {c.label: x.scenario_for(x.scenarios[0], c, 10).learning.alpha_scale for c in x.conditions}
    assert scaled == {"agree-end": 10.0, "agree-rc-scale1": 1.0, "agree-rc-scale10": 10.0}
    m = load_experiment("exact-mean")
    pairwise = next(c for c in m.conditions if c.label == "agree-rc-pairwise")
    assert m.scenario_for(m.scenarios[0], pairwise).agreement.update == "pairwise"


HEAD = '[experiment]\nname = "bad"\nscenarios = ["locomotion-15"]\n'
OK_CONDITION = '[[conditions]]\nlabel = "a"\ncondition = "dgaps"\n'


@pytest.mark.parametrize(
    "text, names",
    [
        ('[[conditions]]\ncondition = "dgaps"\n', "missing [experiment]"),
        (HEAD, "no [[conditions]]"),
        (HEAD + '[[conditions]]\ncondition = "nope"\n', "conditions[0].condition = 'nope'"),
        (HEAD + '[[conditions]]\ncondition = "dgaps"\nalpha = 1\n', "conditions[0]: unknown key alpha"),
        (HEAD + OK_CONDITION + OK_CONDITION, "conditions[1].label = 'a' is used twice"),
        (HEAD + '[[conditions]]\ncondition = "dgaps"\nlearning = { alpha_scale = "x" }\n', "learning.alpha_scale"),
        (HEAD + '[[conditions]]\ncondition = "dgaps"\nlearning = { speed = 1 }\n', "learning.speed"),
        (HEAD.replace('name = "bad"', 'name = "bad"\nruns = 0') + OK_CONDITION, "runs = 0"),
        (HEAD.replace("locomotion-15", "nowhere-7") + OK_CONDITION, "nowhere-7"),
        (HEAD + OK_CONDITION + '[reference.locomotion-15]\nnon_gait = { b = "1" }\n', "no condition labelled 'b'"),
        (HEAD + OK_CONDITION + "[reference.elsewhere]\n", "reference.elsewhere"),
        ("[experiment\n", "not valid TOML"),
    ],
)
def test_bad_experiment_file_is_one_clear_error(tmp_path, capsys, text, names):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_experiment(spec)
    assert str(spec) in str(info.value) and names in str(info.value)
    assert main(["experiment", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]


def test_unknown_experiment_name_lists_the_shipped_ones():
    with pytest.raises(ExperimentError, match="reward-agreement"):
        load_experiment("no-such-experiment")


# ---------------------------------------------------------------------------
# render


def test_render_writes_a_strip_and_a_gif(central_dir, tmp_path):
    out = tmp_path / "gait.png"
    assert main(["render", str(central_dir), "--run", "1", "--steps", "20", "--out", str(out)]) == 0
    with Image.open(out) as png:
        assert png.format == "PNG" and png.width > 200
    with Image.open(out.with_suffix(".gif")) as gif:
        assert gif.format == "GIF" and gif.n_frames == 5  # t = 0, 5, 10, 15, 20


def test_render_of_a_missing_run_is_one_error(central_dir, capsys):
    assert main(["render", str(central_dir), "--run", "7"]) == 2
    assert "no finished run 7" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# statistics against scipy called directly


TABLE = {
    "dgaps": [9120, 8800, 9900, 7400, 9990],
    "dgaps-mean": [3100, 2900, 4000, 3550, 2200],
    "agree-end": [2500, 3100, 2700, 4100, 3000],
}


def test_kruskal_is_scipys_and_printed_as_the_seed_does():
    k = kruskal(TABLE)
    ref = stats.kruskal(*TABLE.values())
    assert math.isclose(k.h, ref.statistic, rel_tol=1e-12) and math.isclose(k.p, ref.pvalue, rel_tol=1e-12)
    assert (k.df, k.n) == (2, 15)
    assert k.text == f"chi2(2, 15) = {ref.statistic:.2f}, {format_p(ref.pvalue)}"
    assert kruskal({"a": [1, 1], "b": [1, 1]}).text == "chi2(1, 4) undefined: every value is the same"
    with pytest.raises(ValueError):
        kruskal({"a": [1, 2]})


def test_posthoc_is_scipys_mann_whitney_with_holms_adjustment():
    pairs = posthoc(TABLE)
    assert [(q.a, q.b) for q in pairs] == [("dgaps", "dgaps-mean"), ("dgaps", "agree-end"), ("dgaps-mean", "agree-end")]
    raw = [stats.mannwhitneyu(TABLE[q.a], TABLE[q.b], alternative="two-sided").pvalue for q in pairs]
    assert [q.p for q in pairs] == pytest.approx(raw)
    ranked = sorted(raw)  # Holm by hand: 3 p, 2 p, 1 p in ascending order, kept monotone
    holm = {ranked[0]: 3 * ranked[0], ranked[1]: max(3 * ranked[0], 2 * ranked[1]),
            ranked[2]: max(3 * ranked[0], 2 * ranked[1], ranked[2])}
    assert [q.p_holm for q in pairs] == pytest.approx([min(1.0, holm[p]) for p in raw])
    assert pairs[0].text.startswith("dgaps vs dgaps-mean: U = 25.0,")
    assert posthoc({"a": [1, 1], "b": [1, 1]})[0].p_holm == 1.0


@pytest.mark.parametrize("p, text", [(3.2e-7, "p < 1e-6"), (4e-6, "p < 1e-5"), (0.0002, "p = 0.0002"),
                                     (0.0432, "p = 0.043"), (0.56, "p = 0.56")])
def test_p_values_are_written_as_the_seed_writes_them(p, text):
    assert format_p(p) == text


def test_mean_se_is_scipys_sem():
    v = [10, 10, 9, 10, 0, 10, 10, 10, 10, 10]
    m, se = mean_se(v)
    assert m == pytest.approx(np.mean(v)) and se == pytest.approx(stats.sem(v))
    assert mean_se([4.0]) == (4.0, 0.0)


def test_learning_speed_is_the_first_episode_past_90_percent_of_the_runs_max():
    rng = np.random.default_rng(1)
    dx = np.concatenate([np.zeros(300), np.linspace(0, 10, 500), np.full(700, 10.0)]) + rng.normal(0, 0.5, 1500)
    # Independent smoothing: a trailing mean over up to 100 episodes.
    s = np.array([dx[max(0, e - 99): e + 1].mean() for e in range(len(dx))])
    expected = int(np.flatnonzero(s > 0.9 * s.max())[0])
    assert learning_speed(dx) == expected
    assert 700 < expected < 900
    assert learning_speed(np.full(50, -1.0)) == 0


def test_the_pareto_front_keeps_what_nothing_beats():
    # (bytes, dx): the second costs more than the first and learns less; equal points both stay.
    assert frontier.pareto([1, 2, 3, 3], [5, 4, 6, 6]) == [True, False, True, True]
