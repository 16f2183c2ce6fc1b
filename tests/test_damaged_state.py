"""Damaged state: a resume falls back, for every process together, to the newest generation all hold intact.

First ``resume_point`` on run directories written by the coordinator's and the modules' own writers, each
damaged one file kind at a time. Then one zenoh run (4 modules, checkpoints every 2 episodes) is stopped by a
planned coordinator kill in episode 7; copies of its directory are damaged
one file kind at a time (a torn journal row, a truncated theta, a note
that does not parse, a missing theta, a coordinator checkpoint that does not
parse) and resumed with ``dgaps run --resume``: each says in one line what
it fell back to and ends equal to the uninterrupted run (the local engine's,
which the zenoh run equals). Damage that leaves no common generation is
one line, exit 2, and changes no file.
"""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.cli.main import main
from coordinator.engine.local import run_local
from coordinator.core.journal import JOURNAL_FILE, PREV_STATE_FILE, STATE_FILE, Journal, recover_rows, save_state
from coordinator.core.resume_point import resume_point
from module_node import checkpoint
from module_node.checkpoint import Checkpoint
from scenarios.loader import load, replace, resized
from coordinator.processes.launcher import processes_mentioning

pytestmark = pytest.mark.timeout(400)

MODULES, EPISODES, STEPS, EVERY = 4, 10, 6, 2
FLAGS = ["run", "locomotion-15", "--engine", "zenoh", "--modules", str(MODULES), "--episodes", str(EPISODES),
         "--set", f"episode.steps={STEPS}", "--condition", "dgaps", "--checkpoint-every", str(EVERY), "--seed", "3"]


def generation(run_dir: Path, module: int, episodes: int) -> tuple[list[Path], Path]:
    """The theta files holding module's checkpoint of `episodes` episodes, and its note.

    Thetas are found by the note's hash, as the loader finds them: generations before any learning hold
    the same theta, and a module stopped while it rotated its generations leaves a note beside the array
    of another one; to damage a checkpoint is to damage every file that holds it.
    """
    folder = run_dir / checkpoint.MODULES_DIR
    for infix in checkpoint.GENERATIONS:
        note = folder / f"module-{module}{infix}.json"
        held = json.loads(note.read_text()) if note.exists() else None
        if held is not None and held["episodes_done"] == episodes:
            digest = held["sha256"]
            arrays = [a for a in folder.glob(f"module-{module}.*npy") if hashlib.sha256(a.read_bytes()).hexdigest() == digest]
            assert arrays, f"module {module}'s generation of {episodes} episodes has no theta"
            return arrays, note
    raise AssertionError(f"module {module} has no generation of {episodes} episodes")


def tear_journal(run: Path) -> None:
    lines = (run / JOURNAL_FILE).read_text().splitlines(keepends=True)
    (run / JOURNAL_FILE).write_text("".join(lines[:6]) + lines[6][:9])  # header, rows 0-4, half of row 5


def truncate(paths: list[Path]) -> None:
    for path in paths:
        path.write_bytes(path.read_bytes()[:100])


DAMAGE = {
    "torn journal row": tear_journal,
    "truncated theta": lambda run: truncate(generation(run, 0, 6)[0]),
    "note that does not parse": lambda run: generation(run, 1, 6)[1].write_text('{"episodes_done": 6, '),
    "missing theta": lambda run: [path.unlink() for path in generation(run, 2, 6)[0]],
    "coordinator checkpoint that does not parse": lambda run: (run / STATE_FILE).write_text("\x00garbage"),
}


def written(run: Path, lost: tuple[int, ...] = ()) -> Path:
    """A run directory as a coordinator killed in episode 7 leaves it: seven journal rows, the coordinator's and
    every module's checkpoints of 4 and 6 episodes (none of 6 from the modules in lost, lost by then)."""
    run.mkdir(parents=True)
    journal = Journal(run, 0)
    journal.start(0)
    for e in range(7):
        journal.append(e, alpha=0.01, beta=1.0, dx=0.1 * e, moves=3, rounds=0)
    rng = np.random.default_rng(0)
    for done in (4, 6):
        save_state(run, {"episodes_done": done, "lost": {str(i): 5 for i in lost if done == 6}})
        for i in range(MODULES):
            if not (done == 6 and i in lost):
                checkpoint.save(run, i, Checkpoint(theta=rng.normal(size=(256, 9)), episodes_done=done))
    return run


@pytest.mark.parametrize("damage", [None, *DAMAGE])
def test_the_resume_point_is_the_newest_generation_every_process_holds(tmp_path, damage):
    run = written(tmp_path / "run-0")
    if damage is not None:
        DAMAGE[damage](run)
    point = resume_point(run, 0, MODULES)
    if damage is None:
        assert point.episodes == 6 and point.notice() is None
    else:
        assert point.episodes == 4 and point.notice().startswith("resuming from episode 4,"), point.notice()
    assert point.rows == recover_rows(run / JOURNAL_FILE, 0)[:point.episodes]
    assert [int(row[1]) for row in point.rows] == list(range(point.episodes))


def test_a_module_lost_by_then_needs_no_checkpoint_and_no_common_generation_is_one_line(tmp_path):
    assert resume_point(written(tmp_path / "lost", lost=(2,)), 0, MODULES).episodes == 6
    run = written(tmp_path / "run-0")
    truncate(generation(run, 0, 6)[0] + generation(run, 0, 4)[0])
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="no generation is held intact by every process") as info:
        resume_point(run, 0, MODULES)
    assert "module 0 holds no intact checkpoint" in str(info.value) and "\n" not in str(info.value)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    for name in (STATE_FILE, PREV_STATE_FILE):
        (run / name).unlink()
    with pytest.raises(ValueError, match="no intact coordinator checkpoint"):
        resume_point(run, 0, MODULES)


@pytest.fixture(scope="module")
def killed(tmp_path_factory) -> Path:
    """A run directory whose coordinator was killed in episode 7 (checkpoints of 6 and 4 episodes)."""
    out = tmp_path_factory.mktemp("damaged") / "killed"
    assert main([*FLAGS, "--fault", "kill-coordinator:episode=7,step=3", "--out", str(out)]) == 1
    assert processes_mentioning(str(out)) == []
    return out


def reference():
    scenario = replace(resized(load("locomotion-15"), MODULES), "episode", episodes=EPISODES, steps=STEPS)
    return run_local(scenario, "dgaps", seed=3)


@pytest.mark.slow
@pytest.mark.parametrize("damage", [None, *DAMAGE])
def test_a_resume_falls_back_to_the_newest_generation_every_process_holds(killed, tmp_path, capsys, damage):
    out = tmp_path / "out"
    shutil.copytree(killed, out)
    if damage is not None:
        DAMAGE[damage](out / "run-0")
    capsys.readouterr()
    assert main([*FLAGS, "--fault", "kill-coordinator:episode=7,step=3", "--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    notices = [line for line in err.splitlines() if "resuming from episode" in line]
    if damage is None:
        assert notices == []
    else:
        assert len(notices) == 1 and "resuming from episode 4," in notices[0], err
    assert_same_run(run_of_dir(out / "run-0"), reference())  # dx, moves, rounds; theta exactly
    assert processes_mentioning(str(out)) == []


@pytest.mark.slow
def test_damage_that_leaves_no_common_generation_is_one_line_and_changes_nothing(killed, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(killed, out)
    run = out / "run-0"
    truncate(generation(run, 0, 6)[0] + generation(run, 0, 4)[0])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main([*FLAGS, "--fault", "kill-coordinator:episode=7,step=3", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no generation is held intact by every process" in err[0], err
    assert "module 0 holds no intact checkpoint" in err[0]
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
