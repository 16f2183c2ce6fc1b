"""dgaps sweep: the grid's settings, a tiny sweep with its heat map and resume, Table 5.1's bands, bad files."""

import json

import pytest
from PIL import Image

from coordinator.analysis.sweep import CellResult, matches
from coordinator.cli.main import main
from scenarios.loader import ScenarioError, load
from scenarios.sweep import load_sweep, reward_factor, shipped_sweeps

TINY = """
[sweep]
name = "tiny"
scenarios = ["locomotion-15"]
conditions = ["dgaps", "central"]
runs = 2
episodes = 40
trials = 2
alpha_start = [0.01, 0.2]
rewards = ["module", "robot"]

[schedules]
constant = { end = 1.0, decay = 0 }
"""


def test_settings_scale_alpha_and_the_tolerance_by_the_rewards_unit():
    s15, s20 = load("locomotion-15"), load("locomotion-20")
    assert reward_factor("module", s15) == 1.0
    assert reward_factor("step", s15) == 1 / 50 and reward_factor("step", s20) == 1 / 100
    assert reward_factor("robot", s15) == 15 and reward_factor("robot", s20) == 20
    sweep = load_sweep("table-5-1")
    assert len(sweep.settings) == 12 and sweep.conditions == ("dgaps", "central", "agree-rc")
    by_label = {s.label: s for s in sweep.settings}
    o = by_label["a0.01-decay-7000-robot"].overrides_for(s20)
    assert o["learning"] == pytest.approx({"alpha_start": 0.2, "alpha_end": 0.02, "alpha_decay": 7000})
    assert o["agreement"]["tolerance"] == pytest.approx(20e-6)
    o = by_label["a0.2-decay-1500-step"].overrides_for(s15)
    assert o["learning"] == pytest.approx({"alpha_start": 0.004, "alpha_end": 0.0004, "alpha_decay": 1500})
    assert "table-5-1" in shipped_sweeps()


def test_tiny_sweep_writes_its_heat_map_and_resumes(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 0
    cells = sorted(str(p.parent.parent.relative_to(out)) for p in out.glob("*/*/*/run-1/metrics.csv"))
    assert cells == [f"locomotion-15/a{a}-constant-{r}/{c}" for a in ("0.01", "0.2") for r in ("module", "robot")
                     for c in ("central", "dgaps")]
    summary = json.loads((out / "locomotion-15" / "a0.2-constant-robot" / "central" / "summary.json").read_text())
    assert summary["settings"]["learning"]["alpha_start"] == pytest.approx(3.0) and summary["sweep"] == "tiny"
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["cells"]) == 8 and all(0 <= c["non_gait"] <= 10 for c in data["cells"])
    assert data["reproduces_table_5_1"] == {"locomotion-15": []}  # no agree-rc column: no pattern to match
    with Image.open(out / "sweep-heatmap.png") as png:
        assert png.format == "PNG" and png.width > 300
    report = (out / "report.md").read_text()
    assert "| a0.2-constant-robot |" in report and "sweep-heatmap.png" in report
    # Resumed: no run file is rewritten.
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/*/*/run-*/metrics.csv")}
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/*/*/run-*/metrics.csv")} == before
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--episodes", "30", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episode.episodes = 40, now 30" in err[0]
    assert main(["sweep", str(spec), "--out", str(out), "--runs", "1", "--episodes", "30", "--force"]) == 0
    assert not (out / "locomotion-15" / "a0.01-constant-module" / "dgaps" / "run-1").exists()
    assert json.loads((out / "sweep.json").read_text())["episodes"] == 30


def _cells(scenario: str, **non_gait: float) -> list[CellResult]:
    return [CellResult(scenario, "s", c.replace("_", "-"), v, 0.0, 1.0, 0.0) for c, v in non_gait.items()]


def test_table_5_1_pattern_is_judged_by_bands_per_scenario():
    assert matches(_cells("locomotion-15", dgaps=10, central=0.1, agree_rc=1.1), "locomotion-15", "s") is True
    assert matches(_cells("locomotion-15", dgaps=4.8, central=1.0, agree_rc=1.0), "locomotion-15", "s") is False
    assert matches(_cells("locomotion-20", dgaps=10, central=5, agree_rc=6), "locomotion-20", "s") is True
    assert matches(_cells("locomotion-20", dgaps=10, central=9.9, agree_rc=9.9), "locomotion-20", "s") is False
    assert matches(_cells("locomotion-20", dgaps=10, central=5), "locomotion-20", "s") is None
    assert matches(_cells("other", dgaps=10, central=5, agree_rc=6), "other", "s") is None


HEAD = '[sweep]\nname = "bad"\nscenarios = ["locomotion-15"]\nconditions = ["dgaps"]\nepisodes = 10\n'
SCHEDULE = '[schedules]\nc = { end = 1.0, decay = 0 }\n'


@pytest.mark.parametrize("text, names", [
    (HEAD + SCHEDULE, "missing key alpha_start"),
    (HEAD + "alpha_start = [0.1, -1]\n" + SCHEDULE, "alpha_start must be a list of positive numbers"),
    (HEAD + 'alpha_start = [0.1]\nrewards = ["team"]\n' + SCHEDULE, "rewards: 'team'"),
    (HEAD + "alpha_start = [0.1]\n", "missing [schedules]"),
    (HEAD + "alpha_start = [0.1]\n[schedules]\nc = { end = 0, decay = 0 }\n", "schedules.c.end"),
    (HEAD + "alpha_start = [0.1]\n[schedules]\nc = { end = 1.0, decay = 0, x = 1 }\n", "unknown key x"),
    (HEAD.replace('["dgaps"]', '["dgaps", "nope"]') + "alpha_start = [0.1]\n" + SCHEDULE, "'nope'"),
    (HEAD + "alpha_start = [0.1, 0.1]\n" + SCHEDULE, "two settings share a label"),
    ("[sweep\n", "not valid TOML"),
])
def test_bad_sweep_file_is_one_clear_error(tmp_path, capsys, text, names):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_sweep(spec)
    assert str(spec) in str(info.value) and names in str(info.value)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]
