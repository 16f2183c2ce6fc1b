"""`dgaps bench`: its table, and ``--against`` timing another checkout's engine in a child process."""

from pathlib import Path

import pytest

from coordinator.cli.main import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_bench_against_a_checkout_prints_both_times_and_the_ratio(capsys):
    # This very checkout stands in for "another" one: the child imports it from the path given.
    code = main(["bench", "--episodes", "200", "--condition", "central", "--condition", "dgaps",
                 "--env-episodes", "0", "--against", str(ROOT)])
    out = capsys.readouterr().out.splitlines()
    assert code == 0
    assert out[1].split() == ["condition", "seconds", "module-steps/s", "episodes/s", "other", "s", "speed-up"]
    rows = {line.split()[0]: line.split() for line in out[2:]}
    assert set(rows) == {"central", "dgaps"}
    for cells in rows.values():
        ours, theirs, ratio = float(cells[1]), float(cells[4]), float(cells[5].rstrip("x"))
        assert ours > 0 and theirs > 0
        assert abs(ratio - theirs / ours) < 0.1 * ratio  # the table rounds the seconds


def test_bench_against_something_that_is_not_a_checkout_is_one_line(tmp_path, capsys):
    assert main(["bench", "--episodes", "5", "--against", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a dgaps checkout" in err
