"""dgaps faults --lie-study: every cell once, resumed where it stopped, refused in another study's directory.

The study's rows are the engine's runs, so a study stopped part way (its last line cut short by the kill)
and run again must end with exactly the rows of one study run straight through, and its report and plot
must be written.
"""

import json

import pytest

from coordinator.analysis.lie_study import (CELLS_FILE, SCHEMES, SettingsDiffer, cells, lie_study, read_rows,
                                            todo_of, write_report)
from scenarios.loader import load, replace

SCHEME = ("agree-end",)


def small(episodes: int = 12):
    s = replace(load("locomotion-15"), "robot", modules=9, width=3)
    s = replace(s, "episode", steps=8, episodes=episodes, schedule="sequential")
    return replace(s, "agreement", tolerance=1e-3, max_rounds=60)


def _key(r):
    return r["seed"], r["condition"], r["lie"], r["defence"]


def _figures(rows):
    return sorted((_key(r), r["final_dx"]) for r in rows)


def test_a_stopped_study_resumes_to_the_rows_of_one_run_straight_through(tmp_path):
    straight = lie_study(small(), SCHEME, range(2), tmp_path / "straight")
    assert len(straight) == 2 * len(cells(SCHEME)) == 2 * 5 * len(SCHEMES["agree-end"])
    assert len({_key(r) for r in straight}) == len(straight)

    stopped = tmp_path / "stopped"
    stopped.mkdir()
    lines = (tmp_path / "straight" / CELLS_FILE).read_text().splitlines()
    (stopped / CELLS_FILE).write_text("\n".join(lines[:7]) + "\n" + lines[7][:20])  # killed while writing row 8
    assert len(read_rows(stopped)) == 7
    assert len(todo_of(small(), SCHEME, range(2), stopped)) == len(straight) - 7
    resumed = lie_study(small(), SCHEME, range(2), stopped)
    assert _figures(resumed) == _figures(straight)
    assert all(json.loads(line) for line in (stopped / CELLS_FILE).read_text().splitlines())
    assert todo_of(small(), SCHEME, range(2), stopped) == []
    assert len(lie_study(small(), SCHEME, range(2), stopped)) == len(straight)  # nothing left to run

    report, plot = write_report(small(), resumed, stopped, "dgaps faults x --lie-study")
    text = report.read_text()
    assert "dgaps faults x --lie-study" in text and "agree-end" in text and "inflate" in text
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_a_study_refuses_a_directory_of_another_scenario(tmp_path):
    lie_study(small(), SCHEME, range(1), tmp_path)
    with pytest.raises(SettingsDiffer, match="another scenario or episode count"):
        todo_of(small(episodes=13), SCHEME, range(1), tmp_path)
