"""Gait shape (aspect ratio, layers, the tests) and the agreed value of neighbour averaging against the mean."""

import json

import numpy as np
import pytest

from coordinator import results
from coordinator.analysis.agreed_value import agreement_summary, episode_agreement
from coordinator.analysis.gait_shape import compare, frame_shape, shape_of_dir, summary
from coordinator.cli.main import main
from coordinator.runs.summary import summarize
from coordinator.engine.local import RunResult, run_local
from scenarios.loader import load, replace

SCENARIO = load("locomotion-15")


def test_frame_shape_of_the_start_rectangle_and_of_a_thread():
    rect = np.array([(i % 3, i // 3) for i in range(15)])
    assert frame_shape(rect) == (0.6, 5)
    thread = np.array([(i // 2, i % 2) for i in range(15)])  # two layers, 8 columns
    assert frame_shape(thread) == (4.0, 2)


def test_agreed_value_is_the_degree_weighted_mean_and_below_the_mean_when_an_end_module_moves():
    s = replace(replace(SCENARIO, "robot", modules=4, width=4), "episode", steps=5)
    end = np.array([(x, 0) for x in range(4)])
    start = end - np.array([(0, 0), (0, 0), (0, 0), (5, 0)])  # only the end module (one neighbour) moved
    e = episode_agreement(s, start, end)
    assert e.mean == pytest.approx(1.25)
    assert e.weighted == pytest.approx(10 / 10)  # weights 2, 3, 3, 2: 2 * 5 / 10
    assert e.agreed == pytest.approx(1.0, abs=1e-4) and e.spread < 1e-4 and e.rounds > 1
    # The middle module moving pulls the agreed value above the mean.
    start = end - np.array([(0, 0), (4, 0), (0, 0), (0, 0)])
    e = episode_agreement(s, start, end)
    assert e.mean == pytest.approx(1.0) and e.agreed == pytest.approx(1.2, abs=1e-4)
    stats = agreement_summary([e, episode_agreement(s, end, end)])
    assert stats["episodes"] == 2 and stats["ratio_agreed_to_mean"][1] == pytest.approx(1.2, abs=1e-4)


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    """A central run directory trained briefly, and one whose policy always does NOP (never a gait)."""
    base = tmp_path_factory.mktemp("shape")
    s = replace(SCENARIO, "episode", episodes=1500)
    central = base / "central"
    for r in range(2):
        results.write_run(central, r, run_local(s, "central", seed=0, run=r))
    summarize(central, s, "central", 0, [0, 1], 0.0, "local")
    nop = base / "nop"
    theta = np.zeros((15, 256, 9))
    theta[..., 0] = 50.0
    z = np.zeros(3)
    for r in range(2):
        results.write_run(nop, r, RunResult(dx=z, alpha=z, beta=z, moves=z.astype(int), rounds=z.astype(int), theta=theta))
    summarize(nop, SCENARIO, "dgaps", 0, [0, 1], 0.0, "local")
    return central, nop


def test_shape_counts_only_gait_trials_and_tests_what_it_can(dirs):
    central, nop = dirs
    c = summary(shape_of_dir(central, trials=4))
    n = summary(shape_of_dir(nop, trials=4))
    assert n["policies_with_a_gait"] == 0 and n["aspect_median"] is None and n["gait_trials"] == 0
    assert c["trials"] == 8 and c["policies_with_a_gait"] == len(c["aspect"]) == len(c["layers"])
    assert all(1 <= v <= 15 for v in c["layers"])
    assert "not testable" in compare(c, n)["aspect"]["text"]
    apart = compare({"aspect": [0.6, 0.7, 0.8, 0.9], "layers": [5, 5, 4, 4]},
                    {"aspect": [3.0, 3.5, 4.0, 4.5], "layers": [2, 2, 2, 3]})
    assert apart["aspect"]["n"] == [4, 4] and apart["aspect"]["p"] < 0.05 and apart["layers"]["p"] < 0.05


def test_shape_and_agreed_commands_write_their_files(dirs, tmp_path, capsys):
    central, nop = dirs
    assert main(["shape", str(central), str(nop), "--trials", "2", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "shape.json").read_text())
    assert set(data["conditions"]) == {"central", "nop"} and "central vs nop" in data["tests"]
    assert (tmp_path / "shape.png").stat().st_size > 1000
    assert main(["agreed", str(central), "--episodes", "3", "--out", str(tmp_path)]) == 0
    got = json.loads((tmp_path / "agreed.json").read_text())[str(central)]
    assert got["episodes"] == 6 and got["max_error_of_weighted_mean"] < 1e-3
    assert "agreed / mean" in capsys.readouterr().out
    assert main(["agreed", "--learn", "locomotion-15", "--runs", "1", "--episodes", "40", "--out", str(tmp_path)]) == 0
    learned = json.loads((tmp_path / "agreed.json").read_text())["learning locomotion-15"]
    assert learned["episodes"] == 40 and learned["max_error_of_weighted_mean"] is None
    assert learned["max_spread"] < 1e-3  # agree-end converges: every module learns from one value
    assert main(["shape", str(central), str(central)]) == 2
    assert main(["agreed"]) == 2
