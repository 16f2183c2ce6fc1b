"""--tensorboard: the event files, read back with tbparse, hold metrics.csv's values."""

import sys

import numpy as np
from tbparse import SummaryReader

from coordinator import results
from coordinator.analysis.tensorboard import TAGS
from coordinator.cli.main import main


def _scalars(logdir):
    df = SummaryReader(str(logdir), extra_columns={"dir_name"}).scalars
    return {(d, tag): g.sort_values("step") for (d, tag), g in df.groupby(["dir_name", "tag"])}


def _assert_matches(scalars, name, run_path, runs):
    for r in runs:
        cols = results.read_metrics(results.run_dir(run_path, r) / "metrics.csv")
        cols["dx_smoothed"] = results.smoothed(cols["dx"])
        for tag in TAGS:
            got = scalars[(f"{name}/run-{r}", tag)]
            assert got["step"].tolist() == cols["episode"].tolist()
            # TensorBoard scalars are float32.
            assert np.array_equal(got["value"].to_numpy(np.float32), cols[tag].astype(np.float32)), (r, tag)


def test_run_logs_one_tensorboard_run_per_run_with_the_metrics(tmp_path):
    out, tb = tmp_path / "out", tmp_path / "tb"
    assert main(["run", "locomotion-15", "--condition", "agree-rc", "--modules", "6", "--episodes", "40",
                 "--runs", "2", "--workers", "1", "--out", str(out), "--tensorboard", str(tb)]) == 0
    scalars = _scalars(tb)
    assert {d for d, _ in scalars} == {"agree-rc/run-0", "agree-rc/run-1"}
    assert {tag for _, tag in scalars} == set(TAGS)  # the in-process engine sends no bytes (test_wire_count: zenoh's)
    _assert_matches(scalars, "agree-rc", out, [0, 1])
    assert scalars[("agree-rc/run-0", "rounds")]["value"].max() > 0  # agree-rc exchanges: rounds are logged
    # Again into the same folder: the run's events are replaced, not doubled.
    assert main(["run", "locomotion-15", "--condition", "agree-rc", "--modules", "6", "--episodes", "40",
                 "--workers", "1", "--out", str(out), "--force", "--tensorboard", str(tb)]) == 0
    assert len(list((tb / "agree-rc" / "run-0").iterdir())) == 1
    assert len(_scalars(tb)[("agree-rc/run-0", "dx")]) == 40


EXPERIMENT = """
[experiment]
name = "tb"
scenarios = ["locomotion-15"]
runs = 2
episodes = 30
trials = 1

[[conditions]]
label = "own"
condition = "dgaps"

[[conditions]]
label = "mean"
condition = "dgaps-mean"

[reference.locomotion-15]
kruskal = "chi2(1, 20) = 9.99, p = 0.001"
"""


def test_experiment_logs_every_condition_and_run(tmp_path):
    spec = tmp_path / "tb.toml"
    spec.write_text(EXPERIMENT)
    out, tb = tmp_path / "out", tmp_path / "tb"
    assert main(["experiment", str(spec), "--out", str(out), "--workers", "1", "--tensorboard", str(tb)]) == 0
    scalars = _scalars(tb)
    assert {d for d, _ in scalars} == {f"locomotion-15/{c}/run-{r}" for c in ("own", "mean") for r in (0, 1)}
    for label in ("own", "mean"):
        _assert_matches(scalars, f"locomotion-15/{label}", out / "locomotion-15" / label, [0, 1])


def test_without_tensorboardx_it_is_one_clear_error_before_any_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    out = tmp_path / "out"
    assert main(["run", "locomotion-15", "--episodes", "5", "--out", str(out), "--tensorboard", str(tmp_path / "tb")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tensorboardX" in err[0] and ".[tensorboard]" in err[0]
    assert not list(out.glob("run-*"))
