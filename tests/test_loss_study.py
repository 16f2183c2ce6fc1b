"""Loss in the in-memory stack, and ``dgaps faults --loss-study``.

Without impairment the in-memory stack is the engine, the rewards each
module learned from included (the loss study's loss-free runs come from the
engine). With the scenario's loss and duplication, each module's sends to
other modules go through its own seeded impairment stream, as in a module
process: the drops are reproducible and about the rate asked for, every
episode ends (lost shares close their rounds at the time-out) and the
exchange needs more rounds. The command writes its table, JSON and plot.
"""

import json

import numpy as np
import pytest

from coordinator.analysis.loss_study import lossless_point, lossy_point
from coordinator.checks import assert_same_run
from coordinator.cli.main import main
from coordinator.engine.local import run_local
from coordinator.core.coordinator_core import CoordinatorConfig
from coordinator.core.exchange_clock import ClockTiming
from coordinator.simulation.memory_stack import MemoryStack
from protocol.impairment import Impairment
from protocol.streams import impairment_stream
from scenarios.loader import replace

SEED = 3
TIMING = ClockTiming(round_timeout=0.1)
LEARNING = ("learning.alpha_start=0.5", "learning.alpha_end=0.5", "agreement.tolerance=1e-2")


def stack(s, condition: str) -> MemoryStack:
    cfg = CoordinatorConfig(run_id="loss", scenario=s, condition=condition, seed=SEED, run=0, reply_timeout=1.0,
                            clock=TIMING)
    return MemoryStack(cfg, seed=SEED)


@pytest.mark.parametrize("condition", ["agree-end", "agree-rc"])
def test_without_loss_the_stack_learns_from_the_engines_agreed_rewards(condition, small):
    s = small(8, 8, modules=4, max_rounds=30, settings=LEARNING)
    st = stack(s, condition)
    r = st.run()
    ref = run_local(s, condition, seed=SEED, record_actions=True)
    agreed = np.array([[st.agreed[(e, i)] for i in range(st.n)] for e in range(len(r.dx))])
    r.agreed = agreed
    assert_same_run(r, ref, theta_tol=1e-9, agreed_tol=1e-12)  # dx, moves, rounds; theta, the agreed rewards
    assert st.impairment == {}


def test_loss_drops_what_each_modules_stream_says_and_every_episode_ends(small):
    s = replace(small(8, 8, modules=4, max_rounds=30, settings=LEARNING), "faults", loss=0.3, duplicate=0.1)
    first, again = stack(s, "agree-end"), stack(s, "agree-end")
    r, r2 = first.run(), again.run()
    assert np.array_equal(r.dx, r2.dx) and np.array_equal(r.theta, r2.theta)  # reproducible
    assert len(r.dx) == s.episode.episodes
    clean = run_local(replace(s, "faults", loss=0.0, duplicate=0.0), "agree-end", seed=SEED)
    assert r.rounds.mean() > clean.rounds.mean()  # lost shares keep rounds from converging
    for i, im in first.impairment.items():
        # The same stream, as many sends as moved the stack's stream: the same drops and duplicates.
        replay, sends = Impairment(impairment_stream(SEED, 0, i), 0.3, 0.1), 0
        while replay._rng.bit_generator.state != first.impairment_rng[i].bit_generator.state:
            replay.send(None, 0.0)
            sends += 1
        assert (replay.dropped, replay.duplicated) == (im.dropped, im.duplicated)
        assert 0.2 < im.dropped / sends < 0.4, (i, im.dropped, sends)


def test_a_lossy_point_beside_the_loss_free_one(small):
    s = small(10, 8, modules=4, max_rounds=30, settings=LEARNING)
    clean = lossless_point(s, "agree-end", SEED)
    lossy = lossy_point(s, "agree-end", SEED, 0.4, 0.1, TIMING, 1.0)
    assert clean.dropped == 0 and lossy.dropped > 0
    assert lossy.rounds > clean.rounds  # a round missing a share is not converged
    assert all(np.isfinite([p.final_dx, p.disagreement, p.error]).all() for p in (clean, lossy))


def test_the_loss_study_command_writes_its_table_rows_and_plot(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["faults", "locomotion-15", "--loss-study", "--modules", "4", "--episodes", "6", "--set", "episode.steps=6",
            "--seeds", "1", "--condition", "agree-end", "--loss-rates", "0.3", "--out", str(out)]
    rc = main(argv)
    text = capsys.readouterr().out
    assert rc == 0
    assert "within 10%" in text and "30%" in text
    rows = json.loads((out / "loss-study.json").read_text())
    assert [(r["loss"], r["duplicate"]) for r in rows] == [(0.0, 0.0), (0.3, 0.1)]
    assert (out / "loss-study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    points = sorted(p.name for p in (out / "points").iterdir())
    assert points == ["agree-end-seed0-loss0-dup0.json", "agree-end-seed0-loss0.3-dup0.1.json"]
    # Again with one more rate: the two points are taken from their files, only the new one runs.
    kept = (out / "points" / points[1]).read_text()
    assert main([*argv[:-3], "0.3,0.4", *argv[-2:]]) == 0
    capsys.readouterr()
    assert (out / "points" / points[1]).read_text() == kept
    assert [r["loss"] for r in json.loads((out / "loss-study.json").read_text())] == [0.0, 0.3, 0.4]
    # A study of one rate still shows every point the directory holds.
    assert main(argv) == 0
    assert [r["loss"] for r in json.loads((out / "loss-study.json").read_text())] == [0.0, 0.3, 0.4]
    capsys.readouterr()
    # Other settings into the same directory: one line, nothing run.
    assert main([*argv, "--set", "episode.steps=7"]) == 2
    assert "made with other settings" in capsys.readouterr().err


@pytest.mark.parametrize("flags, says", [(["--loss-rates", "0.3,x"], "--loss-rates must be comma-separated"),
                                         (["--loss-rates", "1.5"], "strictly between 0 and 1"),
                                         (["--seeds", "0"], "--seeds must be at least 1"),
                                         (["--storm", "5"], "two different commands")])
def test_bad_loss_study_flags_are_one_line_errors(tmp_path, capsys, flags, says):
    out = tmp_path / "nothing"
    assert main(["faults", "locomotion-15", "--loss-study", *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert not out.exists()
